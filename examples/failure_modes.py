"""How each policy's failed episodes fail (examples/failure_modes.yaml; needs pyarrow).

    flywheel status --json | python3 examples/failure_modes.py

Reads the run record on stdin, takes its `episodes_*` stages (collect artifacts of one policy
each) and sorts every episode that did not succeed into one of four kinds, from the state the
simulator recorded (push's state: agent x, y, block x, y, angle, goal x, y):

- escaped: the pusher ended outside the unit square (possible before task revision 2);
- dithering: an action component flipped sign at least 10 times in the last 20 steps, at a
  mean speed command of at least 0.2 (of 1): the policy alternates between two actions;
- stalled: the pusher moved under 0.05 in the last 20 steps (hovering where the policy's
  action is about zero, its sign flipping or not);
- other.

A second table gives, for each policy's stalled episodes, the medians of where they come to
rest: the step from which the pusher stays put, its distance to the block's centre and the
block's distance to the goal; and where the pusher rests in the block's frame (`along` the
line from the block to the goal, positive on the goal's side; `across` it, unsigned): the
share of stalls on the goal's side of the block and the share of those within 0.03 of the
line, where the expert's way round the block (src/sim/push.rs: to the side the pusher is on)
changes sides. A third gives the demonstrations' (the `collect` stage's) speed
commands near the block (the pusher within 0.2 of its centre) and away from it.
"""

import collections
import json
import math
import sys

import pyarrow.parquet as pq


def episodes(path):
    table = pq.read_table(
        path, columns=["episode_index", "frame_index", "observation.state", "action", "next.success"]
    ).to_pydict()
    by = collections.defaultdict(list)
    for e, f, s, a, ok in zip(*table.values()):
        by[e].append((f, s, a, ok))
    return [sorted(v) for v in by.values()]


def kind(steps):
    states = [s for _, s, _, _ in steps]
    actions = [a for _, _, a, _ in steps[:-1]]  # the last frame's action is never taken
    x, y = states[-1][0], states[-1][1]
    if not (-0.01 <= x <= 1.01 and -0.01 <= y <= 1.01):
        return "escaped"
    last = actions[-20:]
    flips = max(
        sum((p[k] > 0) != (q[k] > 0) for p, q in zip(last, last[1:])) for k in range(2)
    )
    speed = sum(math.hypot(*a[:2]) for a in last) / len(last)
    if flips >= 10 and speed >= 0.2:
        return "dithering"
    back = states[-21] if len(states) > 20 else states[0]
    if math.dist(states[-1][:2], back[:2]) < 0.05:
        return "stalled"
    return "other"


def where_it_stops(steps):
    """A stalled episode's last arrival step (after it the pusher moves under 0.01 a step), the
    pusher's distance to the block's centre and the block's to the goal at the end."""
    states = [s for _, s, _, _ in steps]
    t = len(states) - 1
    while t > 0 and math.dist(states[t][:2], states[t - 1][:2]) < 0.01:
        t -= 1
    last = states[-1]
    along, across = block_frame(last)
    return t, math.dist(last[:2], last[2:4]), math.dist(last[2:4], last[5:7]), along, across


def block_frame(state):
    """The pusher's position relative to the block, along the unit vector from the block to
    the goal (positive: on the goal's side) and across it (unsigned)."""
    agent, block, goal = state[0:2], state[2:4], state[5:7]
    u = (goal[0] - block[0], goal[1] - block[1])
    norm = math.hypot(*u) or 1.0
    u = (u[0] / norm, u[1] / norm)
    rel = (agent[0] - block[0], agent[1] - block[1])
    return rel[0] * u[0] + rel[1] * u[1], abs(u[0] * rel[1] - u[1] * rel[0])


def median(values):
    values = sorted(values)
    return values[len(values) // 2] if values else float("nan")


def demonstration_speeds(path):
    """Per behaviour and place (near the block or not): steps, median speed command, and the
    share of steps below 0.2."""
    table = pq.read_table(
        path, columns=["observation.state", "action", "policy", "is_terminal"]
    ).to_pydict()
    speeds = collections.defaultdict(list)
    for s, a, behaviour, terminal in zip(*table.values()):
        if terminal:
            continue
        place = "near the block" if math.dist(s[:2], s[2:4]) < 0.2 else "away from it"
        speeds[(behaviour, place)].append(math.hypot(*a[:2]))
    return {
        key: (len(v), median(v), sum(x < 0.2 for x in v) / len(v))
        for key, v in sorted(speeds.items())
    }


def wilson(k, n, z=1.96):
    """The 95% Wilson score interval of k successes in n, in percent."""
    if n == 0:
        return 0.0, 100.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return 100 * max(0.0, centre - half), 100 * min(1.0, centre + half)


def main():
    run = json.load(sys.stdin)
    kinds = ["escaped", "dithering", "stalled", "other"]
    print("| policy | episodes | succeeded | 95% CI (Wilson) | failed | " + " | ".join(kinds) + " |")
    print("|---" * (5 + len(kinds)) + "|")
    stops = []
    for stage in run["stages"]:
        if not stage["name"].startswith("episodes_") or not stage["artifact"]:
            continue
        eps = episodes(stage["artifact"] + "/data/trajectories.parquet")
        failed = [e for e in eps if not any(ok for *_, ok in e)]
        count = collections.Counter(kind(e) for e in failed)
        cells = " | ".join(str(count[k]) for k in kinds)
        name = stage["name"][len("episodes_"):]
        won = len(eps) - len(failed)
        low, high = wilson(won, len(eps))
        print(
            f"| {name} | {len(eps)} | {won} | {low:.1f}-{high:.1f}% | {len(failed)} | {cells} |"
        )
        stops.append((name, [where_it_stops(e) for e in failed if kind(e) == "stalled"]))
    print()
    print(
        "| stalled episodes of | count | at rest from step (median) | pusher to block "
        "| block to goal | along | across | on the goal's side | of those, across < 0.03 |"
    )
    print("|---" * 9 + "|")
    for name, where in stops:
        if where:
            t, ab, bg, along, across = (median(w[k] for w in where) for k in range(5))
            front = [w for w in where if w[3] > 0]
            line = sum(w[4] < 0.03 for w in front)
            print(
                f"| {name} | {len(where)} | {t} | {ab:.3f} | {bg:.3f} | {along:+.3f} "
                f"| {across:.3f} | {len(front)} | {line} |"
            )
    collect = [s for s in run["stages"] if s["name"] == "collect" and s["artifact"]]
    if collect:
        print()
        print("| demonstrations | where | steps | median speed command | share below 0.2 |")
        print("|---|---|---|---|---|")
        path = collect[0]["artifact"] + "/data/trajectories.parquet"
        for (behaviour, place), (n, mid, low) in demonstration_speeds(path).items():
            print(f"| {behaviour} | {place} | {n} | {mid:.2f} | {low:.2f} |")

if __name__ == "__main__":
    main()
