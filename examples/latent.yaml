# A latent world model in place of the diffusion U-Net (docs/results/latent.md): frames encoded
# to an 8x8 grid, the next grid predicted from the context's grids and the action, decoded
# back; one deterministic pass per imagined step, trained on rollouts through its own frames.
# Everything else is pipelines/push.yaml's round 1 (same base stages and parameters, so one
# store serves both): its reward model's state readers trained again on this model's
# imagination, refinement in it by push.yaml's protocol, and the same oracle link.
# Every figure is on the validation split.
#
#   cargo run --release -- run examples/latent.yaml               (seed 1)
#   cargo run --release -- run examples/latent.yaml --set seed=2  (seed 2)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: latent
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation, judge: state}
  refine: {iterations: 30, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.3}}

stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {policy: expert, episodes: 50}
        - {policy: noisy, std: 0.3, episodes: 150}
        - {policy: random, episodes: 30}
  heldout:
    kind: collect
    params:
      split: validation
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.3, episodes: 16}
        - {policy: random, episodes: 8}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  # push.yaml's round 1 in its diffusion world model, and its oracle link 1 (round 1's
  # protocol with perfect dynamics).
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state}
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}

  latent_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 3000, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, context_frames: 4, latent: {unroll: 6}}
  latent_reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: latent_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  latent_fidelity:
    kind: world_model_eval
    inputs: {world_model: latent_model.model, reward: latent_reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50]}
  latent_refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: latent_model.model, reward: latent_reward.model, data: collect.data}
    params: {judge: state}
  # Without the anchor and twice the iterations: the protocol that lifts the oracle most and
  # that the diffusion model's judge does not hold on every seed (docs/results/no_anchor.md).
  latent_refine_kl0:
    kind: refine
    inputs: {policy: bc.policy, world_model: latent_model.model, reward: latent_reward.model, data: collect.data}
    params: {judge: state, iterations: 60, ppo: {kl_coef: 0.0}}
  oracle_kl0:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 60, ppo: {kl_coef: 0.0}}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined: refine.policy
      latent_refined: latent_refine.policy
      oracle: oracle.policy
      latent_refined_kl0: latent_refine_kl0.policy
      oracle_kl0: oracle_kl0.policy
      world_model: latent_model.model
      reward: latent_reward.model
      starts: heldout.data
