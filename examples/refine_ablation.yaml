# What keeps refinement in imagination from wrecking the BC policy: round 1 of
# pipelines/push.yaml (PPO, 30 iterations x 64 keyframe starts, horizon 10), with and without
# the KL penalty to BC, with a reward model trained on real frames only or also on the world
# model's imagination, and the equal-budget online PPO beside it. Every policy is evaluated on
# the same 200 held-out seeds. Run from the repository root:
#   cargo run --release -- run examples/refine_ablation.yaml
# (about 25 minutes with pipelines/push.yaml's world model, reward model and BC cached).
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: refine-ablation
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  online_ppo: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 200}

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
      split: eval              # seeds no training episode uses
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.3, episodes: 16}
        - {policy: random, episodes: 8}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params:
      steps: 2400
      batch_size: 16
      channels: [16, 32]
      cond_dim: 32
      context_frames: 4
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000}
  reward_real_only:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data}
    params: {steps: 2000}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  fidelity_real_only:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward_real_only.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params:
      # Expert and noisy-expert episodes: 52% real success. The 50 expert episodes alone
      # clone to 6%, 10 of them to 0% (100 held-out episodes each).
      demonstrations: [expert, noisy_expert_0.3]
      steps: 2000
  refine_real_only_free:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_real_only.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.0}
  refine_real_only_free_lr3e5:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_real_only.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.0, lr: 3.0e-5}
  refine_real_only_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_real_only.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.3}
  refine_real_only_kl1:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_real_only.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 1.0}
  refine_free:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.0}
  refine_kl03_t09:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.3, threshold: 0.9}
  refine_kl1_t09:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 1.0, threshold: 0.9}
  refine_kl1:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 1.0}
  grpo_real_only_free:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_real_only.model, data: collect.data}
    params: {algorithm: grpo, iterations: 30, starts: 16, horizon: 10, sampler_steps: 1, kl_coef: 0.0}
  online_free:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 100, kl_coef: 0.0}
  online_free_lr3e5:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 100, kl_coef: 0.0, lr: 3.0e-5}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refine_real_only_free: refine_real_only_free.policy
      refine_real_only_free_lr3e5: refine_real_only_free_lr3e5.policy
      refine_real_only_kl03: refine_real_only_kl03.policy
      refine_real_only_kl1: refine_real_only_kl1.policy
      refine_free: refine_free.policy
      refine_kl03_t09: refine_kl03_t09.policy
      refine_kl1_t09: refine_kl1_t09.policy
      refine_kl1: refine_kl1.policy
      grpo_real_only_free: grpo_real_only_free.policy
      online_free: online_free.policy
      online_free_lr3e5: online_free_lr3e5.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
