# How pipelines/push.yaml's policies fail: its stages (cached on a store that ran it) and each
# policy's episodes on 200 validation seeds, acting with its mean as `evaluate` does. Then
#   cargo run --release -- run examples/failure_modes.yaml
#   cargo run --release -- status --json | python3 examples/failure_modes.py
# (and again with `--set bc.params.frames=2`, `--set bc.params.components=3` or `--set
# bc.params.chunk=2`: every later policy inherits BC's frames, components and chunk)
# sorts every failed episode into escaped (the pusher outside the arena at the end), dithering
# (in the last 20 steps an action component flips sign at least 10 times, at a mean speed
# command of at least 0.2), stalled (the pusher moved under 0.05 in the last 20 steps) or other,
# and says where the stalled ones stop and how fast the demonstrations move.
# The figures: docs/results/failure_modes.md.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: failure_modes
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  # Whole episodes from first frames with a dense progress reward (docs/results/progress.md):
  # the protocol that learns with perfect dynamics. KL 0.1 to the round's starting policy
  # and 60 iterations; the real episodes in the update are what keep the weaker anchor from
  # following a misread judge (validation, two seeds: docs/results/more_rounds.md).
  refine: {iterations: 60, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.1}}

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
    params: {judge: state, real_rollouts: true}   # the fold's real episodes of this policy in every update (Dyna)
  # The same protocol with perfect dynamics and reward: what any world model could reach,
  # chained like the rounds (each link from the previous link's policy).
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
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    # With the weight average the fine-tuned model is better than the one it started from at
    # every horizon (docs/results/closing-the-loop.md).
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  # Each policy's own episodes on 200 validation seeds (mean actions, as evaluate acts).
  episodes_bc:
    kind: collect
    inputs: {policy: bc.policy}
    params: {policy_episodes: 200, split: validation}
  episodes_round_1:
    kind: collect
    inputs: {policy: refine@1.policy}
    params: {policy_episodes: 200, split: validation}
  episodes_round_2:
    kind: collect
    inputs: {policy: refine@2.policy}
    params: {policy_episodes: 200, split: validation}
  episodes_round_3:
    kind: collect
    inputs: {policy: refine@3.policy}
    params: {policy_episodes: 200, split: validation}
  episodes_oracle_3:
    kind: collect
    inputs: {policy: oracle_3.policy}
    params: {policy_episodes: 200, split: validation}
  episodes_expert:
    kind: collect
    params: {split: validation, behaviours: [{policy: expert, episodes: 200}]}

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]     # round 3's policy is evaluated, not folded back
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
