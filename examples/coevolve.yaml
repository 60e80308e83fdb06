# PACE co-evolution in short steps: four rounds, each 15 PPO iterations over whole episodes
# from first frames (no KL), then 50 real episodes of the refined policy folded in, the world
# model fine-tuned on them (with the weight average) and the reward model retrained on its
# imagination, so the learned simulator and reward follow the policy before it strays far.
# Measured on burn's LibTorch backend (docs/results/closing-the-loop.md, "Co-evolution in short steps"): BC 48.5%, rounds
# 53.5 / 50.0 / 47.5 / 47.0%, online PPO 50.5%; with `--set refine.params.threshold=0.97 --set
# evaluate.params.threshold=0.97` rounds 29.5 / 26.0 / 20.5 / 24.5%.
# With 3 denoising steps per imagined frame everywhere (docs/results/closing-the-loop.md) rounds 50.5 /
# 51.5 / 46.0 / 42.5%.
#   cargo run --release --features tch -- run examples/coevolve.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: push-coevolve
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  fold: {task: push, image_size: 32, episodes: 50}
  online_ppo: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 200, split: validation}   # an ablation: choices are made on validation seeds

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
      # Measured at 1,200 steps (docs/results/world-model.md): lr 2e-3 with a weight average beats the 3e-4 default
      # without one trained 3,600 steps, at every horizon.
      lr: 2.0e-3
      ema_decay: 0.995
      channels: [16, 32]
      cond_dim: 32
      context_frames: 4
  reward:
    kind: train_reward
    # Also on the world model's 10-step imagination of the data, labelled with the real
    # outcome: its AUC on imagined keyframe rollouts rises from 0.75 to 0.94.
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params:
      # Expert and noisy-expert episodes: 52% real success. The 50 expert episodes alone
      # clone to 6%, 10 of them to 0% (100 held-out episodes each).
      demonstrations: [expert, noisy_expert_0.3]
      steps: 2000
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params:
      algorithm: ppo
      starts: 64
      sampler_steps: 1
      keyframes: false
      horizon: 50
      iterations: 15
      ppo: {kl_coef: 0.0}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    params: {residual_base: clean, fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  reward_round:
    kind: train_reward
    inputs: {data: fold.data, heldout: heldout.data, world_model: finetune.model}
    params: {steps: 2000}
  fidelity_round:
    kind: world_model_eval
    inputs: {world_model: finetune.model, reward: reward_round.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  online:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine@4.policy}   # its real episodes beyond the demonstrations
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      refined_round_3: refine@3.policy
      refined_round_4: refine@4.policy
      online_ppo: online.policy
      expert: file:pipelines/policies/expert.json
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data

rounds:
  count: 4
  stages: [refine, fold, finetune, reward_round, fidelity_round]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
    reward.model: reward_round.model
