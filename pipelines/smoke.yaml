# A tiny end-to-end pipeline that runs in seconds and exercises the whole machinery: simulator
# data, a tiny diffusion world model and reward model with their fidelity report, a
# checkpointed stand-in for policy refinement, a user command, and two flywheel rounds whose
# fold output feeds the next round. Sizes are far too small to learn anything useful.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: smoke
seed: 7
store: artifacts

defaults:
  collect:
    task: push
    image_size: 16

stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {policy: expert, episodes: 4}
        - {policy: noisy, std: 0.3, episodes: 4}
        - {policy: random, episodes: 2}
  heldout:
    kind: collect
    params:
      split: eval
      behaviours:
        - {policy: expert, episodes: 2}
        - {policy: random, episodes: 2}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 8, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2, checkpoint_every: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data}
    params: {steps: 8, channels: 8, batch_size: 8}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5], episodes: 4, sampler_steps: 1}
  refine:
    kind: steps            # stand-in for policy refinement in imagination
    inputs: {model: world_model.model}
    params: {steps: 20, sleep_ms: 2}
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
      fidelity: fidelity.report
    params:
      run: "ls {inputs.final} > {outputs.summary} && wc -l < {inputs.final}/notes.txt >> {outputs.summary}"
      outputs: [summary]

rounds:
  count: 2
  stages: [world_model, refine, fold]
  carry:
    collect.data: fold.data
