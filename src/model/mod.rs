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
