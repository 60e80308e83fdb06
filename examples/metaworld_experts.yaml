# How often Meta-World's scripted experts solve World4RL's six tasks within 50 flywheel steps,
# at `action_repeat` 2 (simulator steps per flywheel step): 20 validation-split episodes each.
#   FLYWHEEL_PYTHON=.venv/bin/python3 cargo run --release -- run examples/metaworld_experts.yaml
#   cargo run --release -- inspect artifacts/expert_coffee_pull/<fp>/data   (and the others)
# Other repeats: `--set expert_coffee_pull.params.task.action_repeat=4` (one `--set` per stage).
# Results: docs/results/metaworld.md#the-scripted-experts.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: metaworld_experts
seed: 1
store: artifacts

defaults:
  collect: {image_size: 64, max_steps: 50, split: validation, behaviours: [{policy: expert, episodes: 20}]}

stages:
  expert_coffee_pull:
    kind: collect
    params:
      task:
        gym: "metaworld:Meta-World/goal_observable"
        kwargs: {env_name: coffee-pull-v3, seed: 0}
        name: coffee-pull
        camera: corner
        flip: vertical
        expert: "metaworld.policies:SawyerCoffeePullV3Policy"
        action_repeat: 2
        seed_method: seed
        unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
  expert_lever_pull:
    kind: collect
    params:
      task:
        gym: "metaworld:Meta-World/goal_observable"
        kwargs: {env_name: lever-pull-v3, seed: 0}
        name: lever-pull
        camera: corner
        flip: vertical
        expert: "metaworld.policies:SawyerLeverPullV3Policy"
        action_repeat: 2
        seed_method: seed
        unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
  expert_door_lock:
    kind: collect
    params:
      task:
        gym: "metaworld:Meta-World/goal_observable"
        kwargs: {env_name: door-lock-v3, seed: 0}
        name: door-lock
        camera: corner
        flip: vertical
        expert: "metaworld.policies:SawyerDoorLockV3Policy"
        action_repeat: 2
        seed_method: seed
        unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
  expert_hammer:
    kind: collect
    params:
      task:
        gym: "metaworld:Meta-World/goal_observable"
        kwargs: {env_name: hammer-v3, seed: 0}
        name: hammer
        camera: corner
        flip: vertical
        expert: "metaworld.policies:SawyerHammerV3Policy"
        action_repeat: 2
        seed_method: seed
        unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
  expert_handle_pull:
    kind: collect
    params:
      task:
        gym: "metaworld:Meta-World/goal_observable"
        kwargs: {env_name: handle-pull-v3, seed: 0}
        name: handle-pull
        camera: corner
        flip: vertical
        expert: "metaworld.policies:SawyerHandlePullV3Policy"
        action_repeat: 2
        seed_method: seed
        unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
  expert_soccer:
    kind: collect
    params:
      task:
        gym: "metaworld:Meta-World/goal_observable"
        kwargs: {env_name: soccer-v3, seed: 0}
        name: soccer
        camera: corner
        flip: vertical
        expert: "metaworld.policies:SawyerSoccerV3Policy"
        action_repeat: 2
        seed_method: seed
        unwrapped_attrs: {_freeze_rand_vec: false, seeded_rand_vec: true}
