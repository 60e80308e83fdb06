# The flywheel on PushT (Diffusion Policy's and LeRobot's benchmark, re-implemented in
# src/sim/pusht.rs; docs/results/pusht.md): the push planner's demonstrations, a world model
# and reward model of them, BC, one round of PPO in imagination judged by PushT's own rule
# (coverage of the goal T above 0.95) applied to the block pose the reward model reads from
# each imagined frame, the oracle (the same protocol in the simulator), online PPO in the
# simulator with the same count of real episodes beyond the demonstrations, and every policy
# on 400 test-split episodes. Numbers: docs/results/pusht.md.
#
# Run from the repository root: `cargo run --release -- run pipelines/pusht.yaml`.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: pusht
seed: 1
store: artifacts

defaults:
  collect: {task: pusht, image_size: 32}
  online_ppo: {task: pusht, image_size: 32}
  evaluate: {task: pusht, image_size: 32, episodes: 400, judge: state}
  # PushT's episodes last up to 300 steps (the expert's 140 on average): imagination starts
  # anywhere along a recorded episode before it succeeds (keyframes) and runs 50 steps, with
  # a dense reward from the pose error the judge reads (TaskKind::progress).
  refine: {iterations: 30, starts: 64, horizon: 50, keyframes: true, progress_reward: 5.0, ppo: {kl_coef: 0.3}}

stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {policy: expert, episodes: 50}
        - {policy: noisy, std: 0.05, episodes: 100}
        - {policy: random, episodes: 30}
  heldout:
    kind: collect
    params:
      split: validation        # seeds no training episode uses; no reported figure either
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.05, episodes: 8}
        - {policy: random, episodes: 4}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.05], steps: 2000}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state}
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  online:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine.policy}   # its real episodes beyond the demonstrations
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined: refine.policy
      online_ppo: online.policy
      oracle: oracle.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
