# What refinement does to the BC policy of pipelines/push.yaml (round 1): PPO in imagination
# (30 iterations x 64 keyframe starts, horizon 10 unless stated) at several KL weights, with
# bigger batches, a dense reward and GRPO; and PPO in the ground-truth simulator with 1,600
# real episodes at several learning rates and batch sizes, to tell the learner's limits from
# the world model's. Every policy is evaluated on the same 200 held-out seeds. Run from the
# repository root:
#   cargo run --release -- run examples/refine_ablation.yaml
# (about 30 minutes with pipelines/push.yaml's world model, reward model and BC cached).
# The figures are in the README. The previous version of this file (git show
# c282b29:examples/refine_ablation.yaml) measured the world model before its action planes.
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
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params:
      # Expert and noisy-expert episodes: 52% real success. The 50 expert episodes alone
      # clone to 6%, 10 of them to 0% (100 held-out episodes each).
      demonstrations: [expert, noisy_expert_0.3]
      steps: 2000
  refine_kl1:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 1.0, lr: 3.0e-4}
  refine_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.3, lr: 3.0e-4}
  refine_kl01:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.1, lr: 3.0e-4}
  refine_kl03_s256:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 10, starts: 256, horizon: 10, sampler_steps: 1, kl_coef: 0.3, lr: 3.0e-4}
  refine_kl03_prob:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, kl_coef: 0.3, reward: probability, lr: 3.0e-4}
  grpo_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: grpo, iterations: 30, starts: 16, horizon: 10, sampler_steps: 1, kl_coef: 0.3, lr: 3.0e-4}
  refine_b256_lr1e4_kl0:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 15, starts: 256, horizon: 10, sampler_steps: 1, lr: 1.0e-4, kl_coef: 0.0}
  refine_b256_lr1e4_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 15, starts: 256, horizon: 10, sampler_steps: 1, lr: 1.0e-4, kl_coef: 0.3}
  online_free:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 1600, kl_coef: 0.0, lr: 3.0e-4, starts: 16}
  on_lr3e5_b64:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 1600, kl_coef: 0.0, lr: 3.0e-5, starts: 64}
  on_lr1e4_b64:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 1600, kl_coef: 0.0, lr: 1.0e-4, starts: 64}
  on_lr3e5_b16:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 1600, kl_coef: 0.0, lr: 3.0e-5, starts: 16}
  on_lr1e5_b64:
    kind: online_ppo
    inputs: {policy: bc.policy}
    params: {episodes: 1600, kl_coef: 0.0, lr: 1.0e-5, starts: 64}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refine_kl1: refine_kl1.policy
      refine_kl03: refine_kl03.policy
      refine_kl01: refine_kl01.policy
      refine_kl03_s256: refine_kl03_s256.policy
      refine_kl03_prob: refine_kl03_prob.policy
      grpo_kl03: grpo_kl03.policy
      refine_b256_lr1e4_kl0: refine_b256_lr1e4_kl0.policy
      refine_b256_lr1e4_kl03: refine_b256_lr1e4_kl03.policy
      online_free: online_free.policy
      on_lr3e5_b64: on_lr3e5_b64.policy
      on_lr1e4_b64: on_lr1e4_b64.policy
      on_lr3e5_b16: on_lr3e5_b16.policy
      on_lr1e5_b64: on_lr1e5_b64.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
