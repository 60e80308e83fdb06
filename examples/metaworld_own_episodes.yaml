# pipelines/metaworld.yaml (coffee-pull) with the policy's own episodes from round 1 on: a fold
# of BC (50 episodes in Meta-World, its sampled actions) before round 1, the world model
# fine-tuned on them, and every round's updates learning from the starting policy's folded
# episodes beside the imagined ones (refine's `real_rollouts`, scored by Meta-World's recorded
# success). Revisions C and D (docs/results/metaworld.md) refine a policy whose own behaviour
# the world model never saw, and imagination calls 91-100% of its episodes successes from the
# first iteration; push's rounds gain from round 2 on, once the model and the updates hold the
# policy's own episodes. The BC fold's 50 episodes count in the real budget (round 3: 180), and
# the online baseline gets the same. Validation split; no oracle (an hour a link).
#
#   FLYWHEEL_PYTHON=.venv/bin/python3 cargo run --release -- run examples/metaworld_own_episodes.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: metaworld_own_episodes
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
  evaluate: {task: *coffee_pull, image_size: 32, episodes: 100, split: validation}
  refine: {iterations: 60, starts: 64, horizon: 50, keyframes: false, real_rollouts: true, ppo: {kl_coef: 0.1}}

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
  # BC's own episodes in Meta-World, and the world model fine-tuned on them, before round 1.
  fold_bc:
    kind: fold
    inputs: {data: collect.data, policy: bc.policy}
  finetune_bc:
    kind: train_world_model
    inputs: {data: fold_bc.data, init: world_model.model}
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: finetune_bc.model, reward: reward.model, data: fold_bc.data}
  fold:
    kind: fold
    inputs: {data: fold_bc.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: finetune_bc.model}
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
    fold_bc.data: fold.data
    finetune_bc.model: finetune.model
