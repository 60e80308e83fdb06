# What resolution PushT needs (docs/results/pusht.md): at 32x32 the reward model's state head
# misreads the T's pose by 23-28 units and 1.45 rad, and BC solves none of 400 test episodes.
# The same demonstrations (pipelines/pusht.yaml's collect: 50 planner, 100 noisy-planner at
# std 0.05, 30 random episodes) rendered at 32, 64 and 96 px; at each, a state reader (the
# reward model's state head alone, on real frames) and BC on the planner's and noisy
# planner's episodes, then BC on 100 validation episodes. The smallest size whose reading
# error is within PushT's tolerance and whose BC solves episodes is pusht.yaml's next size.
# Beside them, readers at 32 and 64 px with keypoints and the angle read on a circle.
#
#   cargo run --release -- run examples/pusht_resolution.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: pusht_resolution
seed: 1
store: artifacts

defaults:
  collect:
    task: pusht
    behaviours:
      - {policy: expert, episodes: 50}
      - {policy: noisy, std: 0.05, episodes: 100}
      - {policy: random, episodes: 30}
  train_reward: {steps: 2000, state: true, members: 1}
  pretrain_policy: {demonstrations: [expert, noisy_expert_0.05], steps: 2000}
  evaluate: {task: pusht, episodes: 100, split: validation}

stages:
  collect: {kind: collect, params: {image_size: 32}}
  collect_64: {kind: collect, params: {image_size: 64}}
  collect_96: {kind: collect, params: {image_size: 96}}
  heldout:
    kind: collect
    params:
      image_size: 32
      split: validation
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.05, episodes: 8}
        - {policy: random, episodes: 4}
  heldout_64:
    kind: collect
    params:
      image_size: 64
      split: validation
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.05, episodes: 8}
        - {policy: random, episodes: 4}
  heldout_96:
    kind: collect
    params:
      image_size: 96
      split: validation
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.05, episodes: 8}
        - {policy: random, episodes: 4}
  reading_32: {kind: train_reward, inputs: {data: collect.data, heldout: heldout.data}}
  reading_64: {kind: train_reward, inputs: {data: collect_64.data, heldout: heldout_64.data}}
  reading_96: {kind: train_reward, inputs: {data: collect_96.data, heldout: heldout_96.data}}
  # The same readers with 16 keypoints and the block's angle read as a point on a circle.
  reading_32_keypoints:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data}
    params: {keypoints: 16, angles: [block_angle]}
  reading_64_keypoints:
    kind: train_reward
    inputs: {data: collect_64.data, heldout: heldout_64.data}
    params: {keypoints: 16, angles: [block_angle]}
  bc: {kind: pretrain_policy, inputs: {data: collect.data}}
  bc_64: {kind: pretrain_policy, inputs: {data: collect_64.data}}
  bc_96: {kind: pretrain_policy, inputs: {data: collect_96.data}}
  evaluate_32:
    kind: evaluate
    params: {image_size: 32}
    inputs: {bc: bc.policy}
  evaluate_64:
    kind: evaluate
    params: {image_size: 64}
    inputs: {bc: bc_64.policy}
  evaluate_96:
    kind: evaluate
    params: {image_size: 96}
    inputs: {bc: bc_96.policy}
