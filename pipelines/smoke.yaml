# A tiny end-to-end flywheel that runs in seconds and exercises every stage kind of the loop:
# simulator data, a diffusion world model and reward model with their fidelity report,
# behaviour cloning, PPO in imagination, fold-back of real rollouts with world-model
# fine-tuning over two rounds, the equal-budget online baseline, evaluation, and a user
# command. Sizes are far too small to learn anything useful; `pipelines/push.yaml` is the
# real thing.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: smoke
seed: 7
store: artifacts

defaults:
  collect: {task: push, image_size: 16}
  fold: {task: push, image_size: 16, episodes: 2}
  online_ppo: {task: push, image_size: 16, starts: 4}
  evaluate: {task: push, image_size: 16, episodes: 8, imagined_episodes: 4}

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
      split: validation
      behaviours:
        - {policy: expert, episodes: 2}
        - {policy: random, episodes: 2}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 8, batch_size: 4, channels: [8, 16], cond_dim: 16, context_frames: 2, checkpoint_every: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 8, channels: 8, batch_size: 8, progress: true, imagined: {horizon: 3, every: 4, sampler_steps: 1}}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5], episodes: 4, sampler_steps: 1}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {steps: 10, batch_size: 8, channels: 4, hidden: 16, frames: 2}   # the frame before too
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {iterations: 2, starts: 4, horizon: 3, checkpoint_every: 1, keep_rollouts_every: 1, progress_reward: 1.0, ppo: {minibatch: 8}}
  # The same protocol in the ground-truth simulator, replaying collect's expert episodes to
  # their keyframes (an oracle).
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, start_policies: [expert], iterations: 2, starts: 4, horizon: 3, keep_rollouts_every: 1, progress_reward: 1.0, ppo: {minibatch: 8}}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    params: {fine_tune: true, steps: 4, batch_size: 4}
  online:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine@2.policy}   # its real episodes beyond the demonstrations
    params: {max_steps: 10}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_1: refine@1.policy
      refined_2: refine@2.policy
      online_ppo: online.policy
      oracle: oracle.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
    params:
      planning: {policy: refined_2, candidates: 2, futures: 1, horizon: 2, episodes: 2}
  report:
    kind: command
    inputs: {summary: evaluate.summary, data: fold@2.data}
    params:
      run: "cat {inputs.summary}/summary.md > {outputs.report} && ls {inputs.data} >> {outputs.report}"
      outputs: [report]

rounds:
  count: 2
  stages: [refine, fold, finetune]
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
