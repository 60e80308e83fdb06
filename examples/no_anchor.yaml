# Refinement in imagination without the KL anchor: a judge and a world model that hold where
# the policy goes (docs/results/no_anchor.md). The base stages are pipelines/push.yaml's (same
# parameters, so one store serves both); every figure is on the validation split.
#
#   cargo run --release -- run examples/no_anchor.yaml            (seed 1)
#   cargo run --release -- run examples/no_anchor.yaml --set seed=2 \
#     --only imagined --only oracle --only imagined_tolerance05 --only evaluate_seed2
#     (seed 2's rows, on a store that holds push.yaml's seed-2 base stages)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: no_anchor
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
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

  # KL 0, 60 iterations: push.yaml's judge (docs/results/visible_success.md's last section).
  imagined:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state}
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}

  # The same, with each iteration's imagined action sequences replayed in the simulator
  # (refine's `audit`: the curve's replayed_success_rate; training is unchanged).
  imagined_audit:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true}

  # Lever 1: a judge calibrated on imagination as long as refine's (whole 50-step episodes
  # from a real context every 10 steps) instead of 10-step pieces.
  reward_h50:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3, imagined: {horizon: 50, every: 10}}
  imagined_h50:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_h50.model, data: collect.data}
    params: {judge: state}

  # Lever 2: PACE after the unanchored round: 50 real episodes of its policy folded in, the
  # world model fine-tuned on them (push.yaml's finetune), a second unanchored round.
  fold:
    kind: fold
    inputs: {data: collect.data, policy: imagined.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  imagined_round_2:
    kind: refine
    inputs: {policy: imagined.policy, world_model: finetune.model, reward: reward.model, data: fold.data}
    params: {judge: state}

  # Lever 3: success in imagination only once the judge has read it in two consecutive
  # frames: a reader wrong on one frame in fifty otherwise calls most 50-step
  # failures a success somewhere.
  imagined_confirm2:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, confirm_frames: 2}

  # How strict a judge asks of BC in imagination what the world does: the first iteration of
  # two on the same starts, per tolerance (BC in the simulator: the oracle's first iteration).
  cal_04:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, judge_tolerance: 0.4}
  cal_06:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, judge_tolerance: 0.6}
  cal_08:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, judge_tolerance: 0.8}
  cal_10:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, audit: true, iterations: 2, judge_tolerance: 1.0}

  # Lever 4: a stricter judge in imagination (the read block within half the goal disc's
  # radius), which asks BC no more in imagination than the world does.
  imagined_tolerance05:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, judge_tolerance: 0.5, audit: true}
  imagined_tolerance04:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, judge_tolerance: 0.4, audit: true}

  # Lever 5, on the world model: twice the training (2,400 more steps from push.yaml's, the
  # same rate and weight average), its reward model retrained on its imagination, the same
  # refinement, audited; and its fidelity report beside push.yaml's.
  world_model_long:
    kind: train_world_model
    inputs: {data: collect.data, init: world_model.model}
    params: {fine_tune: true, steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995}
  reward_long:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model_long.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  imagined_long:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_long.model, reward: reward_long.model, data: collect.data}
    params: {judge: state, audit: true}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  fidelity_long:
    kind: world_model_eval
    inputs: {world_model: world_model_long.model, reward: reward_long.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}

  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      imagined: imagined.policy
      imagined_h50: imagined_h50.policy
      imagined_round_2: imagined_round_2.policy
      imagined_confirm2: imagined_confirm2.policy
      imagined_tolerance05: imagined_tolerance05.policy
      imagined_tolerance04: imagined_tolerance04.policy
      imagined_long: imagined_long.policy
      oracle: oracle.policy

  # Seed 2's rows: push.yaml's base stages with `--set seed=2`, then these (see the page).
  evaluate_seed2:
    kind: evaluate
    inputs:
      bc: bc.policy
      imagined: imagined.policy
      imagined_tolerance05: imagined_tolerance05.policy
      oracle: oracle.policy
