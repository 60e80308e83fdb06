# Refinement with perfect dynamics and reward: `refine` with `dynamics: simulator` replays the
# recorded episodes of `collect` to the same keyframes imagination starts from and runs the
# same protocol (PPO or GRPO, horizon, starts, KL to BC) in the ground-truth simulator, scored
# by true success. It separates the two ways refinement in imagination can fail: if the
# protocol cannot lift BC even here, no world model will; if it can, the gap to imagination is
# the world model's and the reward model's. collect, heldout and bc are push.yaml's stages
# (cached in a store that ran it); no world model is needed. Every policy is evaluated on the
# same 200 held-out seeds. Run from the repository root:
#   cargo run --release -- run examples/oracle_refine.yaml
# The figures are in docs/results/closing-the-loop.md.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: oracle-refine
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 200, split: validation}   # an ablation: choices are made on validation seeds
  refine: {dynamics: simulator, iterations: 30, starts: 64, horizon: 10}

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
    params:
      demonstrations: [expert, noisy_expert_0.3]
      steps: 2000
  # push.yaml's refine protocol, in the simulator.
  ppo_kl1:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {ppo: {kl_coef: 1.0}}
  ppo_kl03:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {ppo: {kl_coef: 0.3}}
  ppo_kl0:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {ppo: {kl_coef: 0.0}}
  ppo_kl03_h20:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 20, ppo: {kl_coef: 0.3}}
  # GRPO (16 starts x 8 rollouts).
  grpo_kl03:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {algorithm: grpo, starts: 16, ppo: {kl_coef: 0.3}}
  grpo_kl0:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {algorithm: grpo, starts: 16, ppo: {kl_coef: 0.0}}
  # Longer rollouts from the same keyframes.
  ppo_kl0_h20:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 20, ppo: {kl_coef: 0.0}}
  ppo_kl0_h30:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 30, ppo: {kl_coef: 0.0}}
  ppo_kl03_h30:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 30, ppo: {kl_coef: 0.3}}
  # Whole episodes from first frames: online PPO on the data's seeds.
  ppo_kl0_first_h50:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 50, keyframes: false, ppo: {kl_coef: 0.0}}
  ppo_kl0_first_h50_it60:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 50, keyframes: false, iterations: 60, ppo: {kl_coef: 0.0}}
  ppo_kl0_first_h50_it120:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 50, keyframes: false, iterations: 120, ppo: {kl_coef: 0.0}}
  # First frames, but only the first 25 steps (the horizon up to which the world model beats
  # copy-last), bootstrapped on the critic after that.
  ppo_kl0_first_h25:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 25, keyframes: false, ppo: {kl_coef: 0.0}}
  ppo_kl03_first_h25:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 25, keyframes: false, ppo: {kl_coef: 0.3}}
  ppo_kl0_h50:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {horizon: 50, ppo: {kl_coef: 0.0}}
  # Real episodes of BC itself (sampling its actions), for starts on the states it visits.
  bc_rollouts:
    kind: fold
    inputs: {data: collect.data, policy: bc.policy}
    params: {task: push, image_size: 32, episodes: 64}
  ppo_kl03_bcstarts:
    kind: refine
    inputs: {policy: bc.policy, data: bc_rollouts.data}
    params: {start_policies: [bc], ppo: {kl_coef: 0.3}}
  ppo_kl0_bcstarts:
    kind: refine
    inputs: {policy: bc.policy, data: bc_rollouts.data}
    params: {start_policies: [bc], ppo: {kl_coef: 0.0}}
  ppo_kl1_bcstarts:
    kind: refine
    inputs: {policy: bc.policy, data: bc_rollouts.data}
    params: {start_policies: [bc], ppo: {kl_coef: 1.0}}
  ppo_kl03_bcstarts_h20:
    kind: refine
    inputs: {policy: bc.policy, data: bc_rollouts.data}
    params: {horizon: 20, start_policies: [bc], ppo: {kl_coef: 0.3}}
  # The same, after critic-only iterations (the critic bootstraps every rollout at its horizon).
  ppo_kl03_bcstarts_warm10:
    kind: refine
    inputs: {policy: bc.policy, data: bc_rollouts.data}
    params: {start_policies: [bc], iterations: 40, critic_warmup: 10, ppo: {kl_coef: 0.3}}
  ppo_kl03_bcstarts_warm30:
    kind: refine
    inputs: {policy: bc.policy, data: bc_rollouts.data}
    params: {start_policies: [bc], iterations: 60, critic_warmup: 30, ppo: {kl_coef: 0.3}}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      ppo_kl1: ppo_kl1.policy
      ppo_kl03: ppo_kl03.policy
      ppo_kl0: ppo_kl0.policy
      ppo_kl03_h20: ppo_kl03_h20.policy
      grpo_kl03: grpo_kl03.policy
      grpo_kl0: grpo_kl0.policy
      ppo_kl0_h20: ppo_kl0_h20.policy
      ppo_kl0_h30: ppo_kl0_h30.policy
      ppo_kl03_h30: ppo_kl03_h30.policy
      ppo_kl0_first_h50: ppo_kl0_first_h50.policy
      ppo_kl0_first_h50_it60: ppo_kl0_first_h50_it60.policy
      ppo_kl0_first_h50_it120: ppo_kl0_first_h50_it120.policy
      ppo_kl0_first_h25: ppo_kl0_first_h25.policy
      ppo_kl03_first_h25: ppo_kl03_first_h25.policy
      ppo_kl0_h50: ppo_kl0_h50.policy
      ppo_kl03_bcstarts: ppo_kl03_bcstarts.policy
      ppo_kl0_bcstarts: ppo_kl0_bcstarts.policy
      ppo_kl1_bcstarts: ppo_kl1_bcstarts.policy
      ppo_kl03_bcstarts_h20: ppo_kl03_bcstarts_h20.policy
      ppo_kl03_bcstarts_warm10: ppo_kl03_bcstarts_warm10.policy
      ppo_kl03_bcstarts_warm30: ppo_kl03_bcstarts_warm30.policy
