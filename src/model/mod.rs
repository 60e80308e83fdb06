//! Learned models, in burn: the world models (an EDM-preconditioned diffusion U-Net, or a
//! deterministic latent model), their action encodings, the reward classifier, and the
//! fidelity metrics. Nothing here knows about YAML or the orchestrator; stages translate
//! parameters into these types.

pub mod action_encoding;
pub mod context;
pub mod edm;
pub mod kernels;
pub mod latent;
pub mod metrics;
pub mod reward;
pub mod unet;
pub mod world_model;

use std::sync::Mutex;

use burn::prelude::Device;

/// Holds the process's model compute for one stage. burn's device random generator is shared
/// by the process, and its CPU kernels split work over rayon's pool: two stages training at
/// once would interleave weight-init draws and share the pool, and neither would get the
/// results its seed promises (measured: the smoke pipeline's reward AUC changed from run to
/// run with two jobs). Model stages hold this for their whole run; they use both cores anyway.
pub fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    static COMPUTE: Mutex<()> = Mutex::new(());
    COMPUTE
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The device models run on: [`crate::build::BACKEND`]'s.
pub fn default_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        return Device::cuda(0);
    }
    #[cfg(all(feature = "wgpu", not(feature = "cuda")))]
    {
        return Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
    }
    // burn 0.22 marks its LibTorch backend deprecated in favour of CubeCL's `cpu`, whose build
    // downloads LLVM (not possible here); it is still the fastest CPU backend burn has (README).
    #[cfg(all(feature = "tch", not(any(feature = "cuda", feature = "wgpu"))))]
    #[allow(deprecated)]
    {
        return Device::libtorch();
    }
    #[allow(unreachable_code)]
    Device::flex()
}

/// Renumbers a module's parameter ids in visiting order. burn draws each id at random when a
/// parameter is created and a weights file stores them, so the same trained weights saved by
/// two processes differ in those bytes, and so would every fingerprint downstream of them.
struct SequentialIds {
    next: u64,
}

impl SequentialIds {
    fn take(&mut self) -> burn::module::ParamId {
        self.next += 1;
        burn::module::ParamId::from(self.next)
    }
}

impl burn::module::ModuleMapper for SequentialIds {
    fn map_float<const D: usize>(
        &mut self,
        mut param: burn::module::Param<burn::Tensor<D>>,
    ) -> burn::module::Param<burn::Tensor<D>> {
        param.id = self.take();
        param
    }

    fn map_int<const D: usize>(
        &mut self,
        mut param: burn::module::Param<burn::Tensor<D, burn::tensor::Int>>,
    ) -> burn::module::Param<burn::Tensor<D, burn::tensor::Int>> {
        param.id = self.take();
        param
    }

    fn map_bool<const D: usize>(
        &mut self,
        mut param: burn::module::Param<burn::Tensor<D, burn::tensor::Bool>>,
    ) -> burn::module::Param<burn::Tensor<D, burn::tensor::Bool>> {
        param.id = self.take();
        param
    }
}

/// How the learning rate moves over a fixed number of steps.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The same rate at every step.
    #[default]
    Constant,
    /// Half a cosine from the rate down to zero at the last step: a run of a fixed length
    /// ends annealed instead of at its noisiest iterate.
    Cosine,
}

impl LrSchedule {
    /// The rate for step `step` (0-based) of `steps`.
    pub fn at(self, lr: f64, step: usize, steps: usize) -> f64 {
        match self {
            LrSchedule::Constant => lr,
            LrSchedule::Cosine => {
                let progress = step.min(steps) as f64 / steps.max(1) as f64;
                lr * 0.5 * (1.0 + (std::f64::consts::PI * progress).cos())
            }
        }
    }
}

/// An exponential moving average of a module's float parameters, kept on the plain
/// (non-autodiff) device. EDM samples its diffusion models from such an average: a run at a
/// constant rate otherwise ends at whichever noisy iterate its last step left.
pub struct WeightAverage<M> {
    pub average: M,
    decay: f32,
}

impl<M: burn::module::Module> WeightAverage<M> {
    /// `start` is the first average (already on the plain device); `decay` in [0, 1).
    pub fn new(start: M, decay: f32) -> WeightAverage<M> {
        WeightAverage {
            average: start,
            decay,
        }
    }

    /// Folds in `current` (the plain-device copy of the trained module) after `step` updates.
    /// The decay ramps up as (1 + step) / (10 + step) so that the first, far-off iterates do
    /// not linger in the average.
    pub fn update(&mut self, current: &M, step: usize) {
        let decay = self.decay.min((1.0 + step as f32) / (10.0 + step as f32));
        let mut collect = FlatParams(Vec::new());
        current.visit(&mut collect);
        let mut blend = Blend {
            current: collect.0.into_iter(),
            decay,
        };
        self.average = self.average.clone().map(&mut blend);
        assert!(
            blend.current.next().is_none(),
            "the average and the module have the same parameters"
        );
    }
}

/// Draws every lazily initialised parameter of `module` now, on this thread. burn draws a
/// parameter's initial value from the device's random generator on its first use, so modules
/// created in turn but first used on threads of their own would draw in whatever order the
/// threads happen to run.
pub fn materialise<M: burn::module::Module>(module: &M) {
    struct Touch;
    impl burn::module::ModuleVisitor for Touch {
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::Tensor<D>>) {
            let _ = param.val();
        }
    }
    module.visit(&mut Touch);
}

struct FlatParams(Vec<burn::Tensor<1>>);

impl burn::module::ModuleVisitor for FlatParams {
    fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<burn::Tensor<D>>) {
        let value = param.val();
        let n = value.shape().num_elements();
        self.0.push(value.reshape([n]));
    }
}

struct Blend {
    current: std::vec::IntoIter<burn::Tensor<1>>,
    decay: f32,
}

impl burn::module::ModuleMapper for Blend {
    fn map_float<const D: usize>(
        &mut self,
        param: burn::module::Param<burn::Tensor<D>>,
    ) -> burn::module::Param<burn::Tensor<D>> {
        let current = self
            .current
            .next()
            .expect("the average and the module have the same parameters");
        let decay = self.decay;
        param.map(|average| {
            let shape = average.shape();
            average * decay + current.reshape(shape) * (1.0 - decay)
        })
    }
}

/// Why a model artifact could not be read or written, or a network built or trained.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A spec or policy description that is missing or malformed.
    #[error(transparent)]
    File(#[from] crate::data::JsonFileError),
    /// A weights file burn could not read or write.
    #[error("{}: {message}", .path.display())]
    Weights {
        path: std::path::PathBuf,
        message: String,
    },
    #[error("{}: {source}", .path.display())]
    Io {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A configuration or data the model cannot use (says which and why).
    #[error("{0}")]
    Invalid(String),
}

/// Saves final weights so that the file depends on the weights alone (not on the process that
/// made them): parameter ids are renumbered first. Resumable checkpoints keep burn's ids, which
/// their optimiser state is keyed by.
pub fn save_weights<M: burn::module::Module>(
    module: M,
    path: &std::path::Path,
) -> Result<(), ModelError> {
    module
        .map(&mut SequentialIds { next: 0 })
        .save_file(path)
        .map_err(|e| ModelError::Weights {
            path: path.to_path_buf(),
            message: format!("{e:?}"),
        })
}

/// Reads weights saved by [`save_weights`] into `module` (built from the artifact's spec); the
/// error names the file.
pub fn load_weights<M: burn::module::Module>(
    module: M,
    path: &std::path::Path,
) -> Result<M, ModelError> {
    module.try_load_file(path).map_err(|e| ModelError::Weights {
        path: path.to_path_buf(),
        message: format!("{e:?}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::unet::{UNet, UNetConfig};

    #[test]
    fn cosine_schedule_starts_at_the_rate_and_ends_at_zero() {
        assert_eq!(LrSchedule::Cosine.at(1e-3, 0, 100), 1e-3);
        assert!((LrSchedule::Cosine.at(1e-3, 50, 100) - 5e-4).abs() < 1e-12);
        assert!(LrSchedule::Cosine.at(1e-3, 99, 100) < 1e-6);
        assert_eq!(LrSchedule::Constant.at(1e-3, 99, 100), 1e-3);
    }

    #[test]
    fn the_weight_average_moves_by_one_minus_its_decay() {
        let _exclusive = exclusive();
        let device = default_device();
        let linear = || burn::nn::LinearConfig::new(3, 2).init(&device);
        let (start, later) = (linear(), linear());
        let blend = |decay: f32| start.weight.val() * decay + later.weight.val() * (1.0 - decay);
        let gap = |a: burn::Tensor<2>, b: burn::Tensor<2>| (a - b).abs().max().into_scalar::<f32>();
        let mut average = WeightAverage::new(start.clone(), 0.9);
        average.update(&later, 1_000_000);
        assert!(gap(average.average.weight.val(), blend(0.9)) < 1e-6);
        // The first update's decay is ramped down to 1 / 10.
        let mut ramped = WeightAverage::new(start.clone(), 0.9);
        ramped.update(&later, 0);
        assert!(gap(ramped.average.weight.val(), blend(0.1)) < 1e-6);
        assert!(gap(ramped.average.weight.val(), blend(0.9)) > 1e-3);
    }

    #[test]
    fn equal_weights_save_to_equal_bytes() {
        // The device's generator is shared: no other test may draw from it in between.
        let _exclusive = exclusive();
        let dir = tempfile::tempdir().unwrap();
        let device = default_device();
        let config = UNetConfig {
            channels: vec![8, 16],
            blocks: 1,
            cond_dim: 8,
            in_channels: 6,
            out_channels: 3,
            cond_inputs: 4,
            cond_planes: true,
            activation: Default::default(),
        };
        let save = |name: &str| {
            device.seed(7);
            let path = dir.path().join(name);
            save_weights(UNet::new(&config, &device), &path).unwrap();
            std::fs::read(path).unwrap()
        };
        let (first, second) = (save("a.bpk"), save("b.bpk"));
        assert_eq!(first.len(), second.len());
        assert!(first == second, "same weights, different files");
    }
}
