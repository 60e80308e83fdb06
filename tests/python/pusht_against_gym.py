"""Replays flywheel's PushT episodes in gym-pusht (the pymunk original, from PyPI) and compares.

Usage: pusht_against_gym.py TRAJECTORIES.parquet [STEPS]

For every episode of the table: gym-pusht is reset to the episode's first state (agent
position, block pose), the episode's recorded actions are stepped through it open loop, and
the block's pose is compared with flywheel's over the first STEPS steps (default 10). Prints one
JSON object: per-step mean and maximum differences of the block's position and angle, the
episodes whose block lands where ours did after the first step (to 1e-3; a start where the agent
overlaps the block is pushed apart differently), the mean best coverage of the episodes here and
of their replays there, and how many succeed in each (contacts in rapier and Chipmunk differ,
so a long open-loop replay drifts)."""
import json
import math
import sys

import gymnasium as gym
import gym_pusht  # noqa: F401  (registers the environment)
import numpy as np
import pyarrow.parquet as pq

COG = np.array([0.0, 45.0])  # the T's centre of gravity in its own frame (both simulators)


def rot(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def reset_state(state):
    """gym-pusht's reset_to_state sets the position at angle 0 and then turns the body about
    its centre of gravity; the position that lands the origin where flywheel's is."""
    agent, origin, angle = state[:2], np.array(state[2:4]), state[4]
    position = origin + rot(angle) @ COG - COG
    return [agent[0], agent[1], position[0], position[1], angle]


def angle_diff(a, b):
    return (a - b + math.pi) % (2 * math.pi) - math.pi


def main():
    path = sys.argv[1]
    steps = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    table = pq.read_table(path).to_pydict()
    episodes = {}
    for i, e in enumerate(table["episode_index"]):
        episodes.setdefault(e, []).append(i)
    env = gym.make("gym_pusht/PushT-v0", obs_type="state")
    pos_err = [[] for _ in range(steps)]
    ang_err = [[] for _ in range(steps)]
    ours_ok = gym_ok = 0
    exact_first = 0
    best_here, best_there = [], []
    for rows in episodes.values():
        states = [table["observation.state"][i] for i in rows]
        actions = [table["action"][i] for i in rows[:-1]]
        ours_ok += table["next.success"][rows[-2]] if len(rows) > 1 else 0
        env.reset(options={"reset_to_state": reset_state(states[0])})
        succeeded = False
        best = 0.0
        for t, action in enumerate(actions):
            _, _, terminated, _, info = env.step(np.array(action, dtype=np.float64))
            pose = info["block_pose"]
            best = max(best, float(info["coverage"]))
            if t == 0:
                ours = states[1]
                exact_first += float(np.hypot(pose[0] - ours[2], pose[1] - ours[3])) < 1e-3
            if t < steps:
                ours = states[t + 1]
                pos_err[t].append(float(np.hypot(pose[0] - ours[2], pose[1] - ours[3])))
                ang_err[t].append(abs(angle_diff(float(pose[2]), ours[4])))
            succeeded = succeeded or bool(terminated)
        gym_ok += succeeded
        best_there.append(best)
        # flywheel's reward is clip(coverage / 0.95, 0, 1): a coverage below success.
        rewards = [table["next.reward"][i] for i in rows[:-1]]
        best_here.append(min(max(rewards, default=0.0) * 0.95, 1.0))
    print(
        json.dumps(
            {
                "episodes": len(episodes),
                "steps": steps,
                "position_mean": [float(np.mean(v)) for v in pos_err if v],
                "position_max": [float(np.max(v)) for v in pos_err if v],
                "angle_mean": [float(np.mean(v)) for v in ang_err if v],
                "angle_max": [float(np.max(v)) for v in ang_err if v],
                "exact_after_first_step": int(exact_first),
                "best_coverage_here": float(np.mean(best_here)),
                "best_coverage_in_gym_pusht": float(np.mean(best_there)),
                "succeeded_here": int(ours_ok),
                "succeeded_in_gym_pusht": int(gym_ok),
            }
        )
    )


if __name__ == "__main__":
    main()
