# What refinement in imagination does to the BC policy of pipelines/push.yaml (round 1) with
# its world model (2,400 steps at lr 2e-3, weight average 0.995): PPO at smaller KL weights
# than push.yaml's 1.0, a longer horizon, four times the imagined samples, GRPO with and
# without the KL term, PPO after 10 iterations that fit only the critic, PPO rewarded by the
# reward model's probability at every step, and PPO over whole 50-step episodes or their
# first 25 steps from first frames. Collect, world model, reward model and BC are push.yaml's
# stages, so a store that ran push.yaml has them cached. Every policy is evaluated on the
# same 200 held-out seeds. Run from the repository root:
#   cargo run --release -- run examples/refine_ablation.yaml
# The figures are in docs/results/closing-the-loop.md. Earlier versions (git show 8768adf:examples/refine_ablation.yaml
# and c282b29 before it) measured earlier world models, and online PPO in the simulator.
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: refine-ablation
seed: 1
store: artifacts

defaults:
  collect: {task: push, image_size: 32}
  evaluate: {task: push, image_size: 32, episodes: 200, split: validation}   # an ablation: choices are made on validation seeds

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
      split: validation        # seeds no training episode uses; no reported figure either
      behaviours:
        - {policy: expert, episodes: 8}
        - {policy: noisy, std: 0.3, episodes: 16}
        - {policy: random, episodes: 8}
  world_model:
    kind: train_world_model
    inputs: {data: collect.data}
    params:
      residual_base: clean    # the figures of this study predate the `seen` default
      steps: 2400
      batch_size: 16
      # Measured at 1,200 steps (docs/results/world-model.md): lr 2e-3 with a weight average beats the 3e-4 default
      # without one trained 3,600 steps, at every horizon.
      lr: 2.0e-3
      ema_decay: 0.995
      channels: [16, 32]
      cond_dim: 32
      context_frames: 4
  reward:
    kind: train_reward
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params:
      # Expert and noisy-expert episodes: 52% real success. The 50 expert episodes alone
      # clone to 6%, 10 of them to 0% (100 held-out episodes each).
      demonstrations: [expert, noisy_expert_0.3]
      steps: 2000
  ppo_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  ppo_kl01:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 0.1}}
  ppo_kl03_h20:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 20, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  ppo_kl03_s256:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 256, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  grpo_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: grpo, iterations: 30, starts: 16, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  grpo_kl0:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: grpo, iterations: 30, starts: 16, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 0.0}}
  ppo_kl1_warmup:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 40, critic_warmup: 10, starts: 64, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 1.0}}
  ppo_kl03_warmup:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 40, critic_warmup: 10, starts: 64, horizon: 10, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  ppo_kl1_prob:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 10, sampler_steps: 1, reward: probability, ppo: {kl_coef: 1.0}}
  # Whole episodes from the first frames: what works with perfect dynamics
  # (examples/oracle_refine.yaml), here in imagination.
  ppo_first_h50_kl0:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 50, keyframes: false, sampler_steps: 1, ppo: {kl_coef: 0.0}}
  ppo_first_h50_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 50, keyframes: false, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  ppo_first_h25_kl0:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 25, keyframes: false, sampler_steps: 1, ppo: {kl_coef: 0.0}}
  ppo_first_h25_kl03:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {algorithm: ppo, iterations: 30, starts: 64, horizon: 25, keyframes: false, sampler_steps: 1, ppo: {kl_coef: 0.3}}
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      ppo_kl03: ppo_kl03.policy
      ppo_kl01: ppo_kl01.policy
      ppo_kl03_h20: ppo_kl03_h20.policy
      ppo_kl03_s256: ppo_kl03_s256.policy
      grpo_kl03: grpo_kl03.policy
      grpo_kl0: grpo_kl0.policy
      ppo_kl1_warmup: ppo_kl1_warmup.policy
      ppo_kl03_warmup: ppo_kl03_warmup.policy
      ppo_kl1_prob: ppo_kl1_prob.policy
      ppo_first_h50_kl0: ppo_first_h50_kl0.policy
      ppo_first_h50_kl03: ppo_first_h50_kl03.policy
      ppo_first_h25_kl0: ppo_first_h25_kl0.policy
      ppo_first_h25_kl03: ppo_first_h25_kl03.policy
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data
