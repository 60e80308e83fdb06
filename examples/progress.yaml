# A dense reward grounded in the task state, with perfect dynamics (the oracle) and in
# imagination, against success alone. The progress potential is push's block-to-goal distance
# plus half the agent-to-block distance (`TaskKind::progress`); `progress_reward: W` adds W times
# its change each step to the success reward (potential-based shaping). In the simulator the
# potential comes from the true state; in imagination from the reward model's progress head,
# which learns it from real frames and from the world model's imagination of them labelled with
# the real state (train_reward `progress: true`). Every variant starts from push.yaml's BC
# policy with push.yaml's collect, world model and BC (cached in a store that ran push.yaml) and
# runs 30 PPO iterations of 64 rollouts; every policy is evaluated on the same 200 validation
# seeds (choices are made here; reported figures come from the test split). Run from the
# repository root:
#   cargo run --release -- run examples/progress.yaml
# The figures are in docs/results/progress.md.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: progress
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 30, starts: 64, ppo: {kl_coef: 0.0}}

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
    params: {residual_base: clean, steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  # The reward model with its progress head, trained as push.yaml's is (real frames and the
  # world model's 10-step imagination of them).
  reward_progress:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true}

  # Perfect dynamics: keyframe starts, 10 steps.
  oracle_h10:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 10}
  oracle_h10_w5:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 10, progress_reward: 5.0}
  oracle_h10_w20:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 10, progress_reward: 20.0}
  # Perfect dynamics: whole episodes from first frames.
  oracle_first_h50:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 50, keyframes: false}
  oracle_first_h50_w5:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 50, keyframes: false, progress_reward: 5.0}

  # The whole-episode learner, tuned with perfect dynamics: a larger step, more epochs per
  # batch, a longer discount, twice the iterations.
  oracle_first_h50_lr3e4:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 50, keyframes: false, ppo: {lr: 3.0e-4}}
  oracle_first_h50_ep10:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 50, keyframes: false, ppo: {epochs: 10}}
  oracle_first_h50_g99:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 50, keyframes: false, ppo: {gamma: 0.99}}
  oracle_first_h50_it60:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, horizon: 50, keyframes: false, iterations: 60}

  # Imagination: the same protocols in the world model, rewarded by the reward model.
  imagined_h10_w5:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_progress.model, data: collect.data}
    params: {horizon: 10, progress_reward: 5.0}
  imagined_first_h50:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_progress.model, data: collect.data}
    params: {horizon: 50, keyframes: false}
  imagined_first_h50_w5:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_progress.model, data: collect.data}
    params: {horizon: 50, keyframes: false, progress_reward: 5.0}

  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      oracle_h10: oracle_h10.policy
      oracle_h10_w5: oracle_h10_w5.policy
      oracle_h10_w20: oracle_h10_w20.policy
      oracle_first_h50: oracle_first_h50.policy
      oracle_first_h50_w5: oracle_first_h50_w5.policy
      oracle_first_h50_lr3e4: oracle_first_h50_lr3e4.policy
      oracle_first_h50_ep10: oracle_first_h50_ep10.policy
      oracle_first_h50_g99: oracle_first_h50_g99.policy
      oracle_first_h50_it60: oracle_first_h50_it60.policy
      imagined_h10_w5: imagined_h10_w5.policy
      imagined_first_h50: imagined_first_h50.policy
      imagined_first_h50_w5: imagined_first_h50_w5.policy
