# The valid pipeline the fault campaign's bad inputs are mutations of (tests/faults/campaign.py).
name: faults
seed: 1
stages:
  c:
    kind: collect
    params: {task: push, image_size: 16, behaviours: [{policy: random, episodes: 2}]}
  w:
    kind: train_world_model
    inputs: {data: c.data}
    params: {steps: 2, channels: [8, 16], cond_dim: 8}
  r:
    kind: train_reward
    inputs: {data: c.data, heldout: c.data}
    params: {steps: 2}
  p:
    kind: pretrain_policy
    inputs: {data: c.data}
    params: {demonstrations: [random], steps: 2}
  f:
    kind: refine
    inputs: {policy: p.policy, world_model: w.model, reward: r.model, data: c.data}
    params: {iterations: 1, starts: 2, horizon: 2}
  o:
    kind: online_ppo
    inputs: {policy: p.policy, budget: f.policy}
    params: {task: push, image_size: 16}
  d:
    kind: fold
    inputs: {data: c.data, policy: f.policy}
    params: {task: push, image_size: 16, episodes: 1}
  e:
    kind: evaluate
    inputs: {bc: p.policy}
    params: {task: push, image_size: 16, episodes: 2}
  m:
    kind: world_model_eval
    inputs: {world_model: w.model, reward: r.model, heldout: c.data}
    params: {horizons: [1, 2]}
  x:
    kind: command
    params: {run: "echo {params.v} > {outputs.out}", outputs: [out], v: "1"}
  h:
    kind: echo
    params: {text: hi}
  s:
    kind: steps
    params: {steps: 3}
