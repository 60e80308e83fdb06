# How right push.yaml's world models are where each round's policy goes: real episodes of BC
# and of the refined policies (validation seeds, acting with the mean as evaluate does), their
# actions replayed open loop from their first frames in the world model that policy was
# refined in (round k's: fine-tuned k - 1 times), read for success from the pixels. The
# fidelity report's `successes_shown` is the share of the real successes the model shows,
# `failures_shown_succeeding` the share of the real failures it shows succeeding anyway:
# imagination's optimism on the policy's own actions (docs/results/policy_fidelity.md).
# The base stages are push.yaml's (one store serves both).
#
#   cargo run --release -- run examples/policy_fidelity.yaml    (and --set seed=2)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: policy_fidelity
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  # Whole episodes from first frames with a dense progress reward (docs/results/progress.md):
  # the protocol that learns with perfect dynamics. KL 0.3 to the starting policy holds a
  # misread judge (validation, two seeds: docs/results/visible_success.md).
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
      split: validation        # seeds no training episode uses; no reported figure either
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
      # docs/results/world-model.md: lr 2e-3 with a weight average beats the 3e-4 default.
      lr: 2.0e-3
      ema_decay: 0.995
      channels: [16, 32]
      cond_dim: 32
      context_frames: 4
  reward:
    kind: train_reward
    # Trained on real frames and on the world model's imagination of them, labelled with the
    # real outcome and state; `state` is what refine's judge reads, as the mean of three
    # models trained apart (validation: docs/results/visible_success.md).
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
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    # With the weight average the fine-tuned model is better than the one it started from at
    # every horizon (docs/results/closing-the-loop.md).
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  # Real episodes of each policy on validation seeds.
  episodes_bc:
    kind: collect
    inputs: {policy: bc.policy}
    params: {split: validation, policy_episodes: 48}
  episodes_round_1:
    kind: collect
    inputs: {policy: refine@1.policy}
    params: {split: validation, policy_episodes: 48}
  episodes_round_2:
    kind: collect
    inputs: {policy: refine@2.policy}
    params: {split: validation, policy_episodes: 48}
  episodes_round_3:
    kind: collect
    inputs: {policy: refine@3.policy}
    params: {split: validation, policy_episodes: 48}
  # Each replayed in the world model its policy was refined in (BC: round 1's).
  fidelity_bc:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: episodes_bc.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1, episodes: 48}
  fidelity_round_1:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: episodes_round_1.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1, episodes: 48}
  fidelity_round_2:
    kind: world_model_eval
    inputs: {world_model: finetune@1.model, reward: reward.model, heldout: episodes_round_2.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1, episodes: 48}
  fidelity_round_3:
    kind: world_model_eval
    inputs: {world_model: finetune@2.model, reward: reward.model, heldout: episodes_round_3.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1, episodes: 48}

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
