# pipelines/push.yaml's result attributed (#47): the same pipeline (same stage names and
# parameters, so one store serves both), and beside its rows
#
#   real-only ablation: the rounds' refine protocol (60 updates, KL 0.1 to the round's start,
#       progress reward 5, the fold's 50 real episodes of the round's policy in every update)
#       with no imagined rollouts. Its round 1 has no episode of BC to learn from, so it is BC;
#       rounds 2 and 3 learn from a fold of the policy before, as the rounds do: 130 real
#       episodes at round 3, as the rounds' round 3. What the rounds gain over it is imagination's.
#   matched online PPO: online PPO as refine learns (the same progress reward and KL weight,
#       each batch of real episodes in 60 updates, as a folded episode joins each of a
#       round's 60), at round 3's 130 real episodes, in two batches of 65.
#   the world model as a judge: evaluate's imagined against real success across the policies
#       (summary.json's judge_agreement), from 256 imagined episodes each.
#
# Nothing here was tuned: every new row takes refine's settings as push.yaml has them. Draws:
# three BC seeds on each of two pipeline seeds (docs/results/attribution.md):
#
#   for s in 1 2; do for b in 1 2 3; do
#     cargo run --release -- run examples/attribution.yaml --set seed=$s --set bc.seed=$b
#   done; done
#   cargo run --release --example draws -- artifacts     # the table over the draws
# yaml-language-server: $schema=../schemas/pipeline.schema.json
name: attribution
seed: 1
store: artifacts

defaults:
  collect: {task: push_disc, image_size: 32}
  fold: {task: push_disc, image_size: 32, episodes: 50}
  online_ppo: {task: push_disc, image_size: 32}
  evaluate: {task: push_disc, image_size: 32, episodes: 400, judge: state}   # imagination judged as refine judges it
  # Whole episodes from first frames with a dense progress reward (docs/results/progress.md):
  # the protocol that learns with perfect dynamics. KL 0.1 to the round's starting policy
  # and 60 iterations; the real episodes in the update are what keep the weaker anchor from
  # following a misread judge (validation, two seeds: docs/results/more_rounds.md).
  refine: {iterations: 60, starts: 64, horizon: 50, keyframes: false, progress_reward: 5.0, ppo: {kl_coef: 0.1}}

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
      steps: 2400
      batch_size: 16
      # docs/results/world-model.md: lr 2e-3 with a weight average beats the 3e-4 default.
      lr: 2.0e-3
      ema_decay: 0.995
      channels: [16, 32]
      cond_dim: 32
      context_frames: 4
  reward:
    kind: train_reward
    # Trained on real frames and on the world model's imagination of them, labelled with the
    # real outcome and state; `state` is what refine's judge reads, as the mean of three
    # models trained apart (validation: docs/results/visible_success.md).
    inputs: {data: collect.data, heldout: heldout.data, world_model: world_model.model}
    params: {steps: 2000, progress: true, state: true, members: 3}
  fidelity:
    kind: world_model_eval
    inputs: {world_model: world_model.model, reward: reward.model, heldout: heldout.data}
    params: {horizons: [1, 5, 10, 25, 50], sampler_steps: 1}
  bc:
    kind: pretrain_policy
    inputs: {data: collect.data}
    params: {demonstrations: [expert, noisy_expert_0.3], steps: 2000}
  refine:
    kind: refine
    inputs: {policy: bc.policy, world_model: world_model.model, reward: reward.model, data: collect.data}
    params: {judge: state, real_rollouts: true}   # the fold's real episodes of this policy in every update (Dyna)
  # The same protocol with perfect dynamics and reward: what any world model could reach,
  # chained like the rounds (each link from the previous link's policy).
  oracle:
    kind: refine
    inputs: {policy: bc.policy, data: collect.data}
    params: {dynamics: simulator}
  oracle_2:
    kind: refine
    inputs: {policy: oracle.policy, data: collect.data}
    params: {dynamics: simulator}
  oracle_3:
    kind: refine
    inputs: {policy: oracle_2.policy, data: collect.data}
    params: {dynamics: simulator}
  fold:
    kind: fold
    inputs: {data: collect.data, policy: refine.policy}
  finetune:
    kind: train_world_model
    inputs: {data: fold.data, init: world_model.model}
    # With the weight average the fine-tuned model is better than the one it started from at
    # every horizon (docs/results/closing-the-loop.md).
    params: {fine_tune: true, steps: 300, batch_size: 16, ema_decay: 0.995}
  # The real-only ablation: refine's protocol on folds, no imagination.
  ablation_fold_1:
    kind: fold
    inputs: {data: collect.data, policy: bc.policy}
  real_only_2:
    kind: refine
    inputs: {policy: bc.policy, data: ablation_fold_1.data}
    params: {dynamics: real_only}
  ablation_fold_2:
    kind: fold
    inputs: {data: ablation_fold_1.data, policy: real_only_2.policy}
  real_only_3:
    kind: refine
    inputs: {policy: real_only_2.policy, data: ablation_fold_2.data}
    params: {dynamics: real_only}
  online_matched:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine@3.policy}
    params: {starts: 65, reuse: 60, progress_reward: 5.0, ppo: {kl_coef: 0.1}}
  online:
    kind: online_ppo
    inputs: {policy: bc.policy, budget: refine@3.policy}   # its real episodes beyond the demonstrations
  evaluate:
    kind: evaluate
    inputs:
      bc: bc.policy
      refined_round_1: refine@1.policy
      refined_round_2: refine@2.policy
      refined_round_3: refine@3.policy
      online_ppo: online.policy
      online_ppo_matched: online_matched.policy
      real_only_round_2: real_only_2.policy
      real_only_round_3: real_only_3.policy
      oracle_round_1: oracle.policy
      oracle_round_2: oracle_2.policy
      oracle_round_3: oracle_3.policy
      expert: file:pipelines/policies/expert.json
      world_model: world_model.model
      reward: reward.model
      starts: heldout.data

rounds:
  count: 3
  stages: [refine, fold, finetune]
  skip_in_last: [fold, finetune]     # round 3's policy is evaluated, not folded back
  carry:
    bc.policy: refine.policy
    collect.data: fold.data
    world_model.model: finetune.model
