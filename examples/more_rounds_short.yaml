# pipelines/push.yaml's flywheel with the same refinement compute cut finer: six rounds of 15
# iterations instead of three of 30, so the world model is fine-tuned on the policy's own
# episodes twice as often (at 50 real episodes a fold, 280 real episodes by round 6 instead of
# 130 by round 3). Validation split (docs/results/more_rounds.md); the base stages are
# push.yaml's (one store serves both).
#
#   cargo run --release -- run examples/more_rounds_short.yaml    (and --set seed=2)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: more_rounds_short
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  online_ppo: {task: push_disc, image_size: 32}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 15, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.3}}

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
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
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
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}

  online_round_6:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine@6.policy}
  evaluate_rounds_short:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      refined_round_3: refine@3.policy
      refined_round_4: refine@4.policy
      refined_round_5: refine@5.policy
      refined_round_6: refine@6.policy
      online_ppo_round_6: online_round_6.policy

rounds:
  count: 6
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
