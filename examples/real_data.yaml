# Real robot data into the flywheel: a ROS 2 bag and a LeRobot dataset merged into one
# trajectory table, then a world model trained on it. Replace the two `file:` paths with your
# recordings; the mappings name your topics and features (see `flywheel schema`, stage kind
# `ingest`). Frames are resized to 32x32; both sources must have the same action dimensions.
#   flywheel run examples/real_data.yaml
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: real_data
seed: 1
store: artifacts

stages:
  ingest:
    kind: ingest
    inputs:
      bag: file:data/robot_run.mcap
      demos: file:data/lerobot_dataset
    params:
      image_size: [32, 32]
      sources:
        bag:
          format: mcap
          image_topic: /camera/image_raw
          action_topic: /joint_commands
          joint_field: position
          rate: 10
          align: hold
          episodes: {gap: 2.0}
          success_at_end: true
        demos:
          format: lerobot
          image: observation.images.top
          state: ""
  world_model:
    kind: train_world_model
    inputs: {data: ingest.data}
    params: {residual_base: clean, steps: 2400, batch_size: 16, channels: [16, 32], context_frames: 4}
