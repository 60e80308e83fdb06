//! PPO's default hyper-parameters, shared by `refine` and `online_ppo`: the equal-budget
//! comparison is only fair if the two differ in where their rollouts come from, not in how
//! they learn from them.

pub fn gamma() -> f32 {
    0.97
}
pub fn lambda() -> f32 {
    0.95
}
/// Measured with online PPO from push's BC policy (54.5%), 1,600 real episodes, no KL
/// (`examples/refine_ablation.yaml`): 3e-4 with 16 episodes per iteration fell to 36.0%;
/// 1e-4 with 64 per iteration rose to 68.0%.
pub fn lr() -> f64 {
    1e-4
}
pub fn epochs() -> std::num::NonZeroUsize {
    super::count(4)
}
pub fn minibatch() -> std::num::NonZeroUsize {
    super::count(128)
}
pub fn clip() -> f32 {
    0.2
}
pub fn value_coef() -> f32 {
    0.5
}
/// Measured on push (200 held-out episodes, PPO 30 x 64 starts in imagination, lr 3e-4): with
/// the world model as committed, KL 0.1 took BC from 54.5% to 27.0%, 0.3 and 1.0 kept 45.5%
/// (`examples/refine_ablation.yaml`); the policy otherwise learns the world model's errors.
pub fn kl_coef() -> f32 {
    1.0
}
