# What imagination gets wrong where the policy goes, and the levers against it: the world
# model's residual target, and a KL term with the whole-episode protocol. Results and reading:
# docs/results/imagination.md. Reuses pipelines/push.yaml's collect, world model, reward model
# and BC (same parameters, so the same cached artifacts) and examples/progress.yaml's progress
# head; every choice here is made on the validation split.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: imagination
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 30, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.0}}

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
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}

  # push.yaml's world model before VERSION 2 (residual from the clean last frame) and its judges.
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {residual_base: clean, steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000}
  reward_progress:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}

  # The same world model trained to add its change to the noised frame it sees.
  world_model_seen:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4, residual_base: seen}
  fidelity_seen:
    kind: world_model_eval
    # Judged by the same reward model as `fidelity`.
    inputs: {world_model: world_model_seen.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  reward_progress_seen:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model_seen.model}
    params: {steps: 2000, progress: true}

  oracle_kl1:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {kl_coef: 1.0}}
  imagined_kl1:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_progress.model, data: collect.data}
    params: {ppo: {kl_coef: 1.0}}
  imagined_seen:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_seen.model, reward: reward_progress_seen.model, data: collect.data}
  oracle_kl03:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {kl_coef: 0.3}}
  imagined_seen_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_seen.model, reward: reward_progress_seen.model, data: collect.data}
    params: {ppo: {kl_coef: 0.3}}
  # The control: imagined frames judged by the task's own rules read from their pixels, so the
  # policy can fool no learned reward, only the world model.
  pixels_seen:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_seen.model, data: collect.data}
    params: {judge: pixels}
  pixels_seen_it60:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_seen.model, data: collect.data}
    params: {judge: pixels, iterations: 60}
  pixels_seen_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model_seen.model, data: collect.data}
    params: {judge: pixels, ppo: {kl_coef: 0.3}}

  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      oracle_kl1: oracle_kl1.policy
      imagined_kl1: imagined_kl1.policy
      imagined_seen: imagined_seen.policy
  evaluate_kl03:
    kind: evaluate
    inputs:
      bc: bc.policy
      oracle_kl03: oracle_kl03.policy
      imagined_seen_kl03: imagined_seen_kl03.policy
  # Where the whole-episode policy's imagined success comes from: the same policies imagined
  # from the held-out first frames, judged by the reward model and by the pixels.
  diagnose:
    kind: evaluate
    inputs:
      bc: bc.policy
      imagined_seen: imagined_seen.policy
      world_model: world_model_seen.model
      reward: reward_progress_seen.model
      starts: heldout.data
  evaluate_pixels:
    kind: evaluate
    inputs:
      bc: bc.policy
      pixels_seen: pixels_seen.policy
      pixels_seen_it60: pixels_seen_it60.policy
      pixels_seen_kl03: pixels_seen_kl03.policy
      world_model: world_model_seen.model
      reward: reward_progress_seen.model
      starts: heldout.data
