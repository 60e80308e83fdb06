# Ablations behind the choices in pipelines/push.yaml; run from the repository root:
#   cargo run --release -- run examples/push_ablation.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: push-ablation
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  fold: {task: push, image_size: 32, episodes: 50}
  online_ppo: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, split: validation}   # an ablation: choices are made on validation seeds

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
      split: validation        # seeds no training episode uses; no reported figure either
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.3, episodes: 16}
        - {policy: random, episodes: 8}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params:
      residual_base: clean    # the figures of this study predate the `seen` default
      steps: 2400
      batch_size: 16
      channels: [16, 32]
      cond_dim: 32
      context_frames: 4
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data}
    params: {steps: 2000}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  # How much demonstration data behaviour cloning needs, and what PPO / GRPO in imagination
  # do to a weak BC policy. Shares collect, world_model and reward with pipelines/push.yaml
  # (same parameters and seed, so the same cached artifacts).
  bc10:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {episodes: 10, steps: 1000}
  bc50:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {steps: 1000}
  bcall:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  ppo:
    kind: refine
    inputs: {policy: bc50.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {iterations: 30, starts: 64, horizon: 10, reward: probability, ppo: {lr: 1.0e-3}}
  grpo:
    kind: refine
    inputs: {policy: bc50.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: grpo, iterations: 30, starts: 8, group: 8, horizon: 10, ppo: {lr: 1.0e-3}}
  evaluate:
    kind: evaluate
    inputs:
      bc10: bc10.policy
      bc50: bc50.policy
      bcall: bcall.policy
      ppo_from_bc50: ppo.policy
      grpo_from_bc50: grpo.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
    params: {episodes: 100}
