//! Learned models, in burn: the diffusion world model (EDM-preconditioned U-Net), its action
//! encodings, the reward classifier, and the fidelity metrics. Nothing here knows about YAML or
//! the orchestrator; stages translate parameters into these types.

pub mod action_encoding;
pub mod edm;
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

/// The device models run on: burn's `flex` CPU backend, or a GPU backend when built with the
/// `cuda` or `wgpu` feature.
pub fn default_device() -> Device {
    #[cfg(feature = "cuda")]
    {
        return Device::cuda(0);
    }
    #[cfg(all(feature = "wgpu", not(feature = "cuda")))]
    {
        return Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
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

/// Saves final weights so that the file depends on the weights alone (not on the process that
/// made them): parameter ids are renumbered first. Resumable checkpoints keep burn's ids, which
/// their optimiser state is keyed by.
pub fn save_weights<M: burn::module::Module>(
    module: M,
    path: &std::path::Path,
) -> Result<(), String> {
    module
        .map(&mut SequentialIds { next: 0 })
        .save_file(path)
        .map_err(|e| format!("{}: {e:?}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::unet::{UNet, UNetConfig};

    #[test]
    fn equal_weights_save_to_equal_bytes() {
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
