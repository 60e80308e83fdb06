# A tiny pipeline that exercises the orchestrator in seconds: fan-out, fan-in, a checkpointed
# "training" stage, a user command, and two flywheel rounds. Later issues grow it into the tiny
# end-to-end flywheel.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: smoke
seed: 7
store: artifacts

defaults:
  steps:
    sleep_ms: 2

stages:
  collect:
    kind: echo
    params:
      text: "episode 0\n"
      repeat: 3
  world_model:
    kind: steps
    inputs:
      data: collect.out
    params:
      steps: 50
  refine:
    kind: concat
    inputs:
      data: collect.out
      model: world_model.out
  fold:
    kind: command
    inputs:
      data: collect.out
      policy: refine.out
    params:
      run: "cat {inputs.data} {inputs.policy} | sort | uniq -c > {outputs.data}"
      outputs: [data]
  report:
    kind: command
    inputs:
      final: fold.data
    params:
      run: "wc -l < {inputs.final} > {outputs.summary}"
      outputs: [summary]

rounds:
  count: 2
  stages: [world_model, refine, fold]
  carry:
    collect.out: fold.data
