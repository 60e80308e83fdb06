# pipelines/push.yaml on the harder `push` task: success is the block's centre within 0.05 of
# the goal's (1.6 px at 32x32), which the 32x32 world model rarely draws (docs/results/
# imagination.md). It is push.yaml's protocol of an earlier revision, not today's: two rounds
# (push.yaml: three), refine's KL 0.3 and 30 iterations (0.1 and 60), no real episodes in
# refine's update (push.yaml's `real_rollouts: true`), one reward model as the judge (three),
# one oracle link (three chained), and imagination judged by the reward model's classifier in
# evaluate (push.yaml's `judge: state`). Its figure is from task revision 1
# (docs/results/visible_success.md); at today's protocol it has not been measured.
#
#   collect (expert / noisy / random)  ->  world model, reward model (success, progress and
#                                          the task state read from frames), fidelity report
#   expert + noisy-expert episodes     ->  BC policy
#   round k: PPO in imagination over whole episodes from first frames, each imagined frame
#            judged by the task's own rules applied to the state the reward model reads
#            -> fold 50 real episodes of the refined policy into the data
#            -> fine-tune the world model on them (used by round k + 1)
#   baseline: online PPO in the simulator with as many real episodes as the flywheel used
#   oracle: round 1's refine protocol with perfect dynamics (the simulator), its ceiling
#   evaluate: every policy on 400 test-split seeds, with success in imagination beside it
#
# Every choice was made on the validation split: docs/results/visible_success.md.
# Run from the repository root: `cargo run --release -- run pipelines/push_precise.yaml`.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: push_precise
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  fold: {task: push, image_size: 32, episodes: 50}
  online_ppo: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 400}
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
    # real outcome and state; `state` is what refine's judge reads.
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true}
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
  # The same protocol with perfect dynamics and reward: what any world model could reach.
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    # With the weight average the fine-tuned model is better than the one it started from at
    # every horizon (docs/results/closing-the-loop.md).
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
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
      oracle_round_1: oracle.policy
      expert: file:pipelines/policies/expert.json
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data

rounds:
  count: 2
  stages: [refine, fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
