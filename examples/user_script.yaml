# A user's Python script as a stage: `flywheel run examples/user_script.yaml`.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: user-script
seed: 1
stages:
  data:
    kind: echo
    params: {text: "a\nb\nc\n"}
  train:
    kind: command
    inputs:
      data: data.out
      script: file:examples/train_script.py   # editing the script reruns the stage
    params:
      run: "python3 {inputs.script} --data {inputs.data} --out {outputs.model} --lr {params.lr}"
      outputs: [model]
      lr: 0.001
