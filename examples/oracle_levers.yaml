# Which learner settings lift the ceiling: PPO over whole episodes in the simulator (the
# oracle, `dynamics: simulator`) from push.yaml's BC policy, with push.yaml's refine defaults
# (30 iterations of 64 episodes from first frames, progress reward 5, KL 0.3) and one setting
# changed per stage. Every policy on the same 200 validation seeds (choices are made here;
# reported figures come from the test split). The collect and BC stages are push.yaml's, so a
# store that ran push.yaml reuses them. Run from the repository root:
#   cargo run --release -- run examples/oracle_levers.yaml
# The figures are in docs/results/oracle_levers.md.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: oracle_levers
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  online_ppo: {task: push_disc, image_size: 32}
  evaluate: {task: push_disc, image_size: 32, episodes: 200, split: validation}
  # Whole episodes from first frames with a dense progress reward (docs/results/progress.md):
  # the protocol that learns with perfect dynamics. KL 0.3 to the starting policy holds a
  # misread judge (validation, two seeds: docs/results/visible_success.md).
  refine: {iterations: 30, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.3}}

stages:
  collect:
    kind: collect
    params:
      behaviours:
        - {policy: expert, episodes: 50}
        - {policy: noisy, std: 0.3, episodes: 150}
        - {policy: random, episodes: 30}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  # A policy network twice as wide (conv channels 32, hidden 256), cloned the same way.
  bc_big:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000, channels: 32, hidden: 256}
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  oracle_lr3:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {lr: 3.0e-4}}
  oracle_s128:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, starts: 128}
  oracle_ep8:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {epochs: 8}}
  oracle_vc01:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {value_coef: 0.1}}
  oracle_vc01_ep8_lr3:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {value_coef: 0.1, epochs: 8, lr: 3.0e-4}}
  oracle_ent:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, ppo: {entropy_coef: 0.01}}
  oracle_warm:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, critic_warmup: 5}
  oracle_grpo:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, algorithm: grpo, starts: 8, group: 8}
  oracle_grpo16:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, algorithm: grpo, starts: 16, group: 4}
  # The two settings that do move it: the KL weight and the number of iterations.
  oracle_it120:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 120}
  oracle_kl01_it60:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 60, ppo: {kl_coef: 0.1}}
  oracle_kl0_it60:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 60, ppo: {kl_coef: 0.0}}
  oracle_kl0_it120:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 120, ppo: {kl_coef: 0.0}}
  oracle_kl0_it240:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 240, ppo: {kl_coef: 0.0}}
  oracle_kl0_it120_lr3:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator, iterations: 120, ppo: {kl_coef: 0.0, lr: 3.0e-4}}
  oracle_big:
    kind: refine
    inputs: {policy: bc_big.policy, data: collect.data}
    params: {dynamics: simulator}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      bc_big: bc_big.policy
      oracle: oracle.policy
      oracle_lr3: oracle_lr3.policy
      oracle_s128: oracle_s128.policy
      oracle_ep8: oracle_ep8.policy
      oracle_vc01: oracle_vc01.policy
      oracle_vc01_ep8_lr3: oracle_vc01_ep8_lr3.policy
      oracle_ent: oracle_ent.policy
      oracle_warm: oracle_warm.policy
      oracle_grpo: oracle_grpo.policy
      oracle_grpo16: oracle_grpo16.policy
      oracle_big: oracle_big.policy
      oracle_it120: oracle_it120.policy
      oracle_kl01_it60: oracle_kl01_it60.policy
      oracle_kl0_it60: oracle_kl0_it60.policy
      oracle_kl0_it120: oracle_kl0_it120.policy
  # The same policies acting with sampled actions (what PPO optimises) instead of the mean.
  evaluate_explore:
    kind: evaluate
    inputs: {bc: bc.policy, oracle: oracle.policy, oracle_lr3: oracle_lr3.policy, oracle_s128: oracle_s128.policy}
    params: {explore: true}
  # The anchor-free oracle for longer, or faster (run alone with `--only oracle_kl0_it120
  # --only oracle_kl0_it240 --only oracle_kl0_it120_lr3 --only evaluate_kl0` on a store
  # where push.yaml ran; `--set seed=2` for seed 2).
  evaluate_kl0:
    kind: evaluate
    inputs:
      bc: bc.policy
      oracle_kl0_it120: oracle_kl0_it120.policy
      oracle_kl0_it240: oracle_kl0_it240.policy
      oracle_kl0_it120_lr3: oracle_kl0_it120_lr3.policy
