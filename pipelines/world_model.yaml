# The learned simulator on the push task: World4RL's data recipe, the diffusion world model,
# the reward model, and their fidelity on held-out episodes (fidelity.json, rollouts.rrd).
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: world-model-push
seed: 1
store: artifacts

stages:
  collect:
    kind: collect
    params:
      task: push
      image_size: 32
      behaviours:
        - {policy: expert, episodes: 50}
        - {policy: noisy, std: 0.3, episodes: 150}
        - {policy: random, episodes: 30}
  heldout:
    kind: collect
    params:
      task: push
      image_size: 32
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
      reference_frame: true
      context_noise: 0.6
      action_encoding: two_hot
      action_bins: 21
      action_planes: true      # without them the model ignores the action (docs/results/world-model.md)
  reward:
    kind: train_reward
    # Real frames and the world model's imagination of them, labelled with the real outcome.
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params:
      steps: 2000
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params:
      horizons: [1, 5, 10, 25, 50]
      sampler_steps: 1
