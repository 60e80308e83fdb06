//! Deriving independent seeds from one: the pipeline seed, a purpose tag and an index go
//! through splitmix64, so episode seeds, training-step seeds and the like never collide.

/// Tag of the training split (simulator episodes, training steps).
pub const TRAIN: u64 = 0x7472_6169_6e00_0000;
/// Tag of the validation split (called the evaluation split before the test split existed,
/// hence its bytes, "eval"), and of evaluation's own random numbers.
pub const VALIDATION: u64 = 0x6576_616c_0000_0000;
/// Tag of the test split: the reported figures.
pub const TEST: u64 = 0x7465_7374_0000_0000;

pub fn mix(seed: u64, tag: u64, index: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(tag)
        .wrapping_add(index.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
