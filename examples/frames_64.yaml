# The visible-success lever at a finer grid: pipelines/push.yaml's round 1 and its oracle link
# with every frame at 64x64 instead of 32x32 (the goal disc's radius, 0.08 of the table, is
# 5.1 px instead of 2.6 px; docs/results/visible_success.md). Everything else is push.yaml's,
# except that the world model's U-Net gets a third level so that its deepest features see as
# much of the table as at 32x32. Every figure is on the validation split.
#
#   cargo run --release -- run examples/frames_64.yaml               (seed 1)
#   cargo run --release -- run examples/frames_64.yaml --set seed=2  (seed 2)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: frames_64
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 64}
  evaluate: {task: push_disc, image_size: 64, episodes: 200, split: validation, judge: state}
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
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32, 32], cond_dim: 32, context_frames: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state}
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined: refine.policy
      oracle: oracle.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
