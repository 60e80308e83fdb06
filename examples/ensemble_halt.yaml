# MOReL's halt on a world-model ensemble: refinement in imagination where every imagined step is
# imagined again by two more world models trained apart on the same data, and a rollout whose
# step the three read too differently (the state judge's goal distance) ends there, unsolved,
# with a penalty (docs/results/ensemble_halt.md). The base stages are pipelines/push.yaml's
# (same parameters, so one store serves both); every figure is on the validation split.
#
#   cargo run --release -- run examples/ensemble_halt.yaml               (seed 1)
#   cargo run --release -- run examples/ensemble_halt.yaml --set seed=2  (seed 2)
# The page's rows are `cal_*`, `evaluate` and `evaluate_halted`.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: ensemble_halt
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 60, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.0}}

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

  # The ensemble's other members: push.yaml's world model trained again from other seeds
  # (their own initialisation and batches).
  world_model_2:
    kind: train_world_model
    seed: 102
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  world_model_3:
    kind: train_world_model
    seed: 103
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}

  # Calibration: BC's first two iterations on the same starts, audited (each imagined action
  # sequence replayed in the simulator), per threshold of the members' spread, in fractions
  # of the goal disc's radius; without the halt BC is judged 84.4% successful in imagination
  # and succeeds 76.6% in the simulator (docs/results/no_anchor.md).
  cal_025:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 0.25}}
  cal_03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 0.3}}
  cal_035:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 0.35}}
  cal_04:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 0.4}}
  cal_05:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 0.5}}
  cal_1:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 1.0}}
  cal_2:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, halt: {members: 3, disagreement: 2.0}}

  # Refinement with the halt at 0.3, where BC's first iteration is judged as successful in
  # imagination as it is in the simulator (76.6%). KL 0 and 60 iterations: the protocol that
  # lifts the oracle most and that imagination without the halt does not hold
  # (docs/results/no_anchor.md: 74.0% / 69.0% on seeds 1 / 2).
  halted:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, halt: {members: 3, disagreement: 0.3}}
  # push.yaml's round 1 (KL 0.3, 30 iterations: 68.0% / 72.0%) with the same halt.
  halted_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, world_model_2: world_model_2.model, world_model_3: world_model_3.model, reward: reward.model, data: collect.data}
    params: {judge: state, iterations: 30, ppo: {kl_coef: 0.3}, halt: {members: 3, disagreement: 0.3}}
  # The oracle of `halted`'s protocol (KL 0, 60 iterations, perfect dynamics).
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      halted: halted.policy
      halted_kl03: halted_kl03.policy
      oracle: oracle.policy
  # `halted` and its oracle alone (`--only evaluate_halted`; seed 2's rows with `--set seed=2`).
  evaluate_halted:
    kind: evaluate
    inputs:
      bc: bc.policy
      halted: halted.policy
      oracle: oracle.policy
