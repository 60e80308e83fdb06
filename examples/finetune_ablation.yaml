# How `finetune` (WoVR's PACE) should fine-tune the world model on folded-back episodes:
# round 1 of examples/rounds_reward.yaml (whole-episode PPO, KL 0.3, 60 iterations; fold of 50
# real episodes), then fine-tuning variants of the same world model on the same data, each
# with a fidelity report on the held-out episodes. Measured on burn's LibTorch backend (docs/results/closing-the-loop.md):
#   cargo run --release --features tch -- run examples/finetune_ablation.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: push-finetune-ablation
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  fold: {task: push, image_size: 32, episodes: 50}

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
  fidelity_no_average:
    kind: world_model_eval
    inputs: {world_model: finetune@1.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  ft_average:
    kind: train_world_model
    inputs: {data: fold@1.data, init: world_model.model}
    params: {residual_base: clean, fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  fidelity_average:
    kind: world_model_eval
    inputs: {world_model: ft_average.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  ft_average_slow:
    kind: train_world_model
    inputs: {data: fold@1.data, init: world_model.model}
    params: {residual_base: clean, fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995, lr: 1.0e-4}
  fidelity_average_slow:
    kind: world_model_eval
    inputs: {world_model: ft_average_slow.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  ft_pretrain_rate:
    kind: train_world_model
    inputs: {data: fold@1.data, init: world_model.model}
    params: {residual_base: clean, fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995, lr: 2.0e-3}
  fidelity_pretrain_rate:
    kind: world_model_eval
    inputs: {world_model: ft_pretrain_rate.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}

rounds:
  count: 1
  stages: [refine, fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
