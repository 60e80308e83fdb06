//! Learned models, in burn: the diffusion world model (EDM-preconditioned U-Net), its action
//! encodings, the reward classifier, and the fidelity metrics. Nothing here knows about YAML or
//! the orchestrator; stages translate parameters into these types.

pub mod action_encoding;
pub mod edm;
pub mod metrics;
pub mod reward;
pub mod unet;
pub mod world_model;

use burn::prelude::Device;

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
