# pipelines/push.yaml's three rounds with a judge that reads positions more closely: the
# reward models' state head also reads 16 keypoints (spatial softmaxes over the encoder's
# second feature map, train_reward's `keypoints`), so the state the task's rule judges is
# read to a fraction of the coarse last grid. With the task's rules read from the frames'
# colours instead (examples/judge_bound.yaml) the rounds come within a few points of the
# oracle; how much of that gap does a closer reader close (docs/results/judge_bound.md)?
# Validation split; the base stages are push.yaml's.
#
#   cargo run --release -- run examples/keypoints.yaml    (and --set seed=2)
# "push.yaml's rounds" here are its rounds until 2026-12-22 (KL 0.3, 30 iterations, imagination
# alone), which the defaults below pin; push.yaml itself now runs 60 at KL 0.1 with real episodes.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: keypoints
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
    params: {steps: 2000, progress: true, state: true, members: 3, keypoints: 16}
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
  # The oracle's best protocol (KL 0, 120 iterations), which imagination holds with the
  # colour-reading control (examples/judge_bound.yaml), with this learned judge.
  refine_free:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, iterations: 120, ppo: {kl_coef: 0.0}}

  evaluate_keypoints:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      refined_round_3: refine@3.policy
      refined_kl0_120_iterations: refine_free.policy

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
