# The push task posed where a 32x32 pixel model can see success (`push_disc`: the block's
# centre on the goal disc, 2.6 px, instead of within 1.6 px), what that does to refinement in
# imagination against the oracle, and a learned judge grounded in the task state. Results and
# reading: docs/results/visible_success.md. Every choice here is made on the validation
# split; pipelines/push.yaml takes the winner (its stages of the same name and parameters are
# these, so the two share their cached artifacts).
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: visible_success
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation}
  refine: {iterations: 30, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.0}}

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
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params: {steps: 2400, batch_size: 16, lr: 2.0e-3, ema_decay: 0.995, channels: [16, 32], cond_dim: 32, context_frames: 4}
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}

  # The whole-episode protocol (docs/results/progress.md) with perfect dynamics, in the world
  # model judged by the learned reward, and in the world model judged by the pixels (control).
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  imagined:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
  pixels:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, data: collect.data}
    params: {judge: pixels}

  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      oracle: oracle.policy
      imagined: imagined.policy
      pixels: pixels.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data

  # A learned judge grounded in the task state: the reward model also reads the positions of
  # the agent, the block and the goal from each frame (trained on real frames and on the world
  # model's imagination of them, labelled with the real state), and refine applies the task's
  # own success rule and progress potential to the positions it reads.
  reward_state:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true}
  state:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_state.model, data: collect.data}
    params: {judge: state}
  evaluate_state:
    kind: evaluate
    inputs:
      bc: bc.policy
      state: state.policy

  # The same policies on 400 test-split episodes: reported, never used for a choice.
  evaluate_test:
    kind: evaluate
    params: {split: test, episodes: 400}
    inputs:
      bc: bc.policy
      oracle: oracle.policy
      imagined: imagined.policy
      state: state.policy
      pixels: pixels.policy

  # A KL term against the collapse of a misread judge (pipelines/push.yaml's seed 2).
  state_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_state.model, data: collect.data}
    params: {judge: state, ppo: {kl_coef: 0.3}}
  evaluate_kl03:
    kind: evaluate
    inputs:
      bc: bc.policy
      state: state.policy
      state_kl03: state_kl03.policy

  # Against exploitation (MOPO): three reward models trained apart; refine reads their mean
  # state, and with `disagreement_penalty` charges each imagined step the members' spread of
  # the block-to-goal distance, so the policy keeps to frames the models agree on. KL 0 (the
  # setting in which seed 2's single judge collapsed) and KL 0.3; pipelines/push.yaml takes
  # `members_kl03` (its reward and refine@1 are these stages' artifacts).
  reward_members:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  members:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_members.model, data: collect.data}
    params: {judge: state}
  members_penalty2:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_members.model, data: collect.data}
    params: {judge: state, disagreement_penalty: 2.0}
  members_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_members.model, data: collect.data}
    params: {judge: state, ppo: {kl_coef: 0.3}}
  evaluate_members:
    kind: evaluate
    inputs:
      bc: bc.policy
      state: state.policy
      members: members.policy
      members_penalty2: members_penalty2.policy
      members_kl03: members_kl03.policy
      state_kl03: state_kl03.policy

  # More iterations, now that a step costs half (model::kernels): push.yaml's protocol (mean
  # of three readers, KL 0.3) and its oracle at 30 and 60 iterations.
  members_kl03_it60:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_members.model, data: collect.data}
    params: {judge: state, iterations: 60, ppo: {kl_coef: 0.3}}
  oracle_kl03:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {kl_coef: 0.3}}
  oracle_kl03_it60:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 60, ppo: {kl_coef: 0.3}}
  evaluate_iterations:
    kind: evaluate
    inputs:
      bc: bc.policy
      members_kl03: members_kl03.policy
      members_kl03_it60: members_kl03_it60.policy
      oracle_kl03: oracle_kl03.policy
      oracle_kl03_it60: oracle_kl03_it60.policy

  # A smaller KL weight, for a higher ceiling: the oracle and push.yaml's judge at KL 0.1.
  members_kl01:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_members.model, data: collect.data}
    params: {judge: state, ppo: {kl_coef: 0.1}}
  oracle_kl01:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {kl_coef: 0.1}}
  evaluate_kl01:
    kind: evaluate
    inputs:
      bc: bc.policy
      members_kl03: members_kl03.policy
      members_kl01: members_kl01.policy
      oracle_kl03: oracle_kl03.policy
      oracle_kl01: oracle_kl01.policy

  # No anchor, twice the iterations: the oracle's best setting (docs/results/oracle_levers.md:
  # 87.0% with perfect dynamics), with push.yaml's judge.
  members_kl0_it60:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward_members.model, data: collect.data}
    params: {judge: state, iterations: 60, ppo: {kl_coef: 0.0}}
  evaluate_kl0_it60:
    kind: evaluate
    inputs:
      bc: bc.policy
      members_kl03: members_kl03.policy
      members_kl0_it60: members_kl0_it60.policy
