//! PPO's default hyper-parameters, shared by `refine` and `online_ppo`: the equal-budget
//! comparison is only fair if the two differ in where their rollouts come from, not in how
//! they learn from them.

pub fn gamma() -> f32 {
    0.97
}
pub fn lambda() -> f32 {
    0.95
}
pub fn lr() -> f64 {
    3e-4
}
pub fn epochs() -> usize {
    4
}
pub fn minibatch() -> usize {
    128
}
pub fn clip() -> f32 {
    0.2
}
pub fn value_coef() -> f32 {
    0.5
}
/// Measured on push (200 held-out episodes, PPO 30 x 64 starts in imagination): without the
/// penalty refinement took BC from 54.5% to 21.5% while its KL to BC grew to 0.2; at 1.0 it
/// stayed within 0.02 of BC and kept 47-51%.
pub fn kl_coef() -> f32 {
    1.0
}
