# World4RL's protocol on a real Meta-World task through the Gymnasium bridge: coffee-pull-v3,
# the first of its six (coffee-pull, lever-pull, door-lock, hammer, handle-pull, soccer).
#
#   collect in Meta-World (50 expert, 150 noisy-expert, 30 random episodes of 50 steps)
#     -> world model, reward model (the environment's own success), fidelity report
#   expert + noisy-expert episodes -> BC policy
#   round k: PPO in imagination over whole episodes from first frames, judged by the reward
#            model -> fold 50 real episodes of the refined policy -> fine-tune the world model
#   baseline: online PPO in Meta-World with as many real episodes as round 3 used
#   oracle: round 1's refine protocol with Meta-World as the dynamics (the ceiling of round 1)
#   evaluate: every policy on test-split seeds in Meta-World (`info["success"]`)
#
# The Python side, once: `python3 -m venv .venv && .venv/bin/pip install -r
# python/requirements/metaworld.txt`, then `FLYWHEEL_PYTHON=.venv/bin/python3 cargo run
# --release -- run pipelines/metaworld.yaml` (MuJoCo renders headless through Mesa's EGL:
# Debian's libegl-mesa0 and libgl1-mesa-dri).
#
# Frames are 32x32, push.yaml's size, from a free camera aimed at the workspace (the same for
# all six tasks): Meta-World's `corner` camera shows the arm and mug a few pixels wide there,
# and a world model trained on its frames ignored the action (docs/results/metaworld.md).
# Two simulator steps per flywheel step (`action_repeat: 2`): the scripted experts need 100-200
# simulator steps, and with 2 they solve 56 of 60 episodes (10 per task) within 50 flywheel
# steps, with 4 55 of 60 (docs/results/metaworld.md). Starts differ per seed: Meta-World's
# `reset` ignores its seed, so the worker calls the environment's `seed(s)` with an unfrozen
# random start vector first.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: metaworld
seed: 1
store: artifacts

defaults:
  collect:
    task: &coffee_pull
      gym: "metaworld:Meta-World/goal_observable"
      kwargs: {env_name: coffee-pull-v3, seed: 0}
      name: coffee-pull
      camera: {lookat: [0, 0.65, 0.15], distance: 0.85, azimuth: 150, elevation: -35}
      expert: "metaworld.policies:SawyerCoffeePullV3Policy"
      action_repeat: 2
      seed_method: seed
      unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
      stop_on_success: false     # World4RL's 50-step episodes: the judge sees success on many frames
    image_size: 32
  fold: {task: *coffee_pull, image_size: 32, episodes: 50}
  online_ppo: {task: *coffee_pull, image_size: 32}
  evaluate: {task: *coffee_pull, image_size: 32, episodes: 100}
  refine: {iterations: 60, starts: 64, horizon: 50, keyframes: false, ppo: {kl_coef: 0.1}}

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
    params: {steps: 2000}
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
  # The same protocol with Meta-World as the dynamics and its own success as the judge,
  # from the same first frames: what a perfect world model and reward model would give
  # round 1 (it spends environment episodes, which a robot does not have).
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, task: *coffee_pull}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  online:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine@3.policy}   # round 3's real episodes, in Meta-World
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      refined_round_3: refine@3.policy
      online_ppo: online.policy
      oracle_round_1: oracle.policy
      expert: file:pipelines/policies/expert.json
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
