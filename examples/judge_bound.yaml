# A control for the judge of imagined frames: pipelines/push.yaml's three rounds with each
# imagined frame judged by the task's own rules read from its colours (`judge: pixels`, a
# control no policy can fool: it reads the block and the goal where the world model drew
# them) instead of by the state the reward models read. Any learned judge of frames (the state
# head, a classifier, DIAMOND's reward/termination head over frame, action and next frame)
# can at best agree with what the frames show, unless it has learned not to believe what the
# world model draws wrong (at today's protocol push.yaml's judge beats it on seed 1:
# docs/results/judge_bound.md). Validation split; the base stages are push.yaml's.
# Beside the rounds, one round with the oracle's best protocol (KL 0, 120 iterations).
#
#   cargo run --release -- run examples/judge_bound.yaml    (and --set seed=2)
# "push.yaml's rounds" here are its rounds until 2026-12-22 (KL 0.3, 30 iterations, imagination
# alone), which the defaults below pin; push.yaml itself now runs 60 at KL 0.1 with real episodes.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: judge_bound
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 30, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.3}}

stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {policy: expert, episodes: 50}
        - {policy: noisy, std: 0.3, episodes: 150}
        - {policy: random, episodes: 30}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, data: collect.data}
    params: {judge: pixels}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  # The oracle's best protocol (docs/results/oracle_levers.md: KL 0, 120 iterations reach
  # BC + 24 with perfect dynamics) with the same unfoolable judge: what one round of
  # imagination in this world model gives when nothing holds the policy to BC.
  refine_free:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, data: collect.data}
    params: {judge: pixels, iterations: 120, ppo: {kl_coef: 0.0}}
  # Is seed 2's collapse under the control the world model's training? The same, with a
  # world model trained twice as long.
  world_model_long:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 4800, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  refine_free_long:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_long.model, data: collect.data}
    params: {judge: pixels, iterations: 120, ppo: {kl_coef: 0.0}}

  evaluate_pixels:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      refined_round_3: refine@3.policy
      refined_kl0_120_iterations: refine_free.policy
      refined_kl0_120_iterations_long_world_model: refine_free_long.policy

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
