# The two levers that each held refinement without the KL anchor, together: the world model
# trained twice as long (4,800 steps; it held the colour-read control at KL 0 on seed 2,
# where the 2,400-step model was exploited) and the reward models' state head reading 16
# keypoints (it held KL 0 on both seeds with push.yaml's world model). Without the anchor,
# 120 iterations in one round, and as three rounds of 40 with fold-back and fine-tuning
# between them (the same iterations; the fold shows the world model the policy's own
# states); beside each, the same protocol with perfect dynamics (the oracle). Validation
# split; the base stages are push.yaml's (docs/results/judge_bound.md).
#
#   cargo run --release -- run examples/long_keypoints.yaml    (and --set seed=2)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: long_keypoints
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 40, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.0}}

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
  world_model_long:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 4800, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  reward_long:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model_long.model}
    params: {steps: 2000, progress: true, state: true, members: 3, keypoints: 16}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  # One round of 120 iterations.
  refine_free:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_long.model, reward: reward_long.model, data: collect.data}
    params: {judge: state, iterations: 120}
  oracle_free:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 120}
  # Three rounds of 40, each folding 50 real episodes of its policy back in.
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_long.model, reward: reward_long.model, data: collect.data}
    params: {judge: state}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model_long.model}
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  # The rounds' protocol with perfect dynamics, chained like the rounds.
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  oracle_2:
    kind: refine
    inputs: {policy: oracle.policy, data: collect.data}
    params: {dynamics: simulator}
  oracle_3:
    kind: refine
    inputs: {policy: oracle_2.policy, data: collect.data}
    params: {dynamics: simulator}

  evaluate_long_keypoints:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_kl0_120_iterations: refine_free.policy
      oracle_kl0_120_iterations: oracle_free.policy
      refined_kl0_round_1: refine@1.policy
      refined_kl0_round_2: refine@2.policy
      refined_kl0_round_3: refine@3.policy
      oracle_kl0_link_1: oracle.policy
      oracle_kl0_link_2: oracle_2.policy
      oracle_kl0_link_3: oracle_3.policy

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model_long.model: finetune.model
