# push.yaml's flywheel with the reward model retrained in every round on the fine-tuned world
# model's imagination (push.yaml keeps round 1's reward model, which learned the frames of the
# world model before fine-tuning), and the protocol that works with perfect dynamics: PPO over
# whole episodes from first frames, KL 0.3 to BC, 60 iterations. A fidelity report per round.
# Measured on burn's LibTorch backend (docs/results/closing-the-loop.md):
#   cargo run --release --features tch -- run examples/rounds_reward.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: push-rounds-reward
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
      iterations: 60
      ppo: {kl_coef: 0.3}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    # push.yaml's fine-tuning before it took the weight average (as measured here).
    params: {residual_base: clean, fine_tune: true, steps: 300, batch_size: 16}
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
    inputs: {policy: bc.policy, budget: refine@2.policy}   # its real episodes beyond the demonstrations
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      online_ppo: online.policy
      expert: file:pipelines/policies/expert.json
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
    params:
      planning: {policy: refined_round_2, candidates: 8, futures: 1, horizon: 4, episodes: 20}

rounds:
  count: 2
  stages: [refine, fold, finetune, reward_round, fidelity_round]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
    reward.model: reward_round.model
