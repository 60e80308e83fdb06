# A tiny pipeline that exercises the whole machinery in seconds: simulator data collection,
# a checkpointed "training" stand-in, user commands, fan-in, and two flywheel rounds whose fold
# output feeds the next round. Later issues swap the stand-ins for the real stages.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: smoke
seed: 7
store: artifacts

defaults:
  steps:
    sleep_ms: 2

stages:
  collect:
    kind: collect
    params:
      task: push
      image_size: 32
      behaviours:
        - {policy: expert, episodes: 4}
        - {policy: noisy, std: 0.3, episodes: 4}
        - {policy: random, episodes: 2}
  world_model:
    kind: steps            # stand-in for train_world_model
    inputs:
      data: collect.data
    params:
      steps: 50
  refine:
    kind: concat           # stand-in for refine
    inputs:
      model: world_model.out
  fold:
    kind: command          # stand-in for fold: next round's data = this round's + notes
    inputs:
      data: collect.data
      policy: refine.out
    params:
      run: "mkdir -p {outputs.data} && cp -r {inputs.data}/. {outputs.data}/ && cat {inputs.policy} >> {outputs.data}/notes.txt"
      outputs: [data]
  report:
    kind: command
    inputs:
      final: fold.data
    params:
      run: "ls {inputs.final} > {outputs.summary} && wc -l < {inputs.final}/notes.txt >> {outputs.summary}"
      outputs: [summary]

rounds:
  count: 2
  stages: [world_model, refine, fold]
  carry:
    collect.data: fold.data
