# PushT's expert, against the original: 20 expert episodes on validation seeds, whose actions
# tests/python/pusht_against_gym.py replays in gym-pusht (docs/results/pusht.md).
#
#   cargo run --release -- run examples/pusht.yaml
#   python3 tests/python/pusht_against_gym.py artifacts/collect/*/data/trajectories.parquet 50
#     (in a Python with tests/python/requirements.txt installed)
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: pusht
seed: 1
store: artifacts
stages:
  collect:
    kind: collect
    params:
      task: pusht
      image_size: 16
      split: validation
      behaviours:
        - {policy: expert, episodes: 20}
