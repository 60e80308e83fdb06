//! What this binary was built with that changes what it computes.

/// The compute backend the models run on, chosen by cargo feature: burn's `flex` CPU backend by
/// default, `cuda` or `wgpu` on a GPU, `libtorch` (feature `tch`) for burn's LibTorch backend.
/// Two backends train different weights from the same seed (other kernels, other rounding), so
/// the orchestrator keeps their artifacts apart by fingerprint.
pub const BACKEND: &str = if cfg!(feature = "cuda") {
    "cuda"
} else if cfg!(feature = "wgpu") {
    "wgpu"
} else if cfg!(feature = "tch") {
    "libtorch"
} else {
    DEFAULT_BACKEND
};

/// The backend of a build without backend features.
pub const DEFAULT_BACKEND: &str = "flex";
