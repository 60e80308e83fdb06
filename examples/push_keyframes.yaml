# The flywheel as pipelines/push.yaml ran it until the visible-success task and the state judge
# (docs/results/visible_success.md): the `push` task, short keyframe rollouts of 10 steps with
# KL 1.0 and the classifier's reward. Its figures are in docs/results/closing-the-loop.md.
# World4RL's recipe with WoVR's stabilisers, two rounds.
#
#   collect (expert / noisy / random)  ->  world model, reward model, fidelity report
#   expert + noisy-expert episodes     ->  BC policy
#   round k: PPO in imagination -> fold 50 real episodes of the refined policy into the data
#            -> fine-tune the world model on them (used by round k + 1)
#   baseline: online PPO in the simulator with as many real episodes as the flywheel used
#   oracle: round 1's refine protocol with perfect dynamics (the simulator), its ceiling
#   evaluate: every policy on 400 test-split seeds, with success in imagination beside it
#
# Run from the repository root: `cargo run --release -- run examples/push_keyframes.yaml`.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: push_keyframes
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  fold: {task: push, image_size: 32, episodes: 50}
  online_ppo: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 400}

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
      iterations: 30
      starts: 64
      horizon: 10
      sampler_steps: 1
      ppo: {kl_coef: 1.0}
  # The same protocol with perfect dynamics and reward: what any world model could reach.
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, algorithm: ppo, iterations: 30, starts: 64, horizon: 10, ppo: {kl_coef: 1.0}}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    # With the weight average the fine-tuned model is better than the one it started from at
    # every horizon; without it 1.4-2.3 dB worse from h = 5 on (examples/finetune_ablation.yaml).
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
    params:
      planning: {policy: refined_round_2, candidates: 8, futures: 1, horizon: 4, episodes: 20}

rounds:
  count: 2
  stages: [refine, fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
