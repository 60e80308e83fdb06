"""Loads a LeRobot export with the real `lerobot` package, offline, as a user would, and checks
what LeRobotDataset gives back. Usage: check_lerobot_load.py DIR EPISODES INDEX TASK R G
ACTION...: the dataset has EPISODES episodes; item INDEX (over the whole dataset) has task
string TASK, its image's top-left pixel is (R, G, _) in 0-255, and its action is ACTION.
Needs `pip install lerobot` (torch): the default test environment does not carry it."""
import os
import sys

os.environ["HF_HUB_OFFLINE"] = "1"
import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, episodes, index, task, red, green = sys.argv[1:7]
action = [float(a) for a in sys.argv[7:]]
ds = LeRobotDataset("local/flywheel", root=root)
assert ds.num_episodes == int(episodes), ds.num_episodes
item = ds[int(index)]
assert item["task"] == task, item["task"]
image = item["observation.image"].numpy()
assert image.shape[0] == 3 and 0.0 <= image.min() and image.max() <= 1.0, image.shape
assert np.allclose(image[:2, 0, 0] * 255, [float(red), float(green)], atol=0.5), image[:, 0, 0] * 255
assert np.allclose(item["action"].numpy(), action, atol=1e-6), (item["action"], action)
# The normaliser's statistics, quantiles included (QUANTILES mode reads q01 and q99).
for key in ("action", "observation.image", "observation.state"):
    stats = ds.meta.stats[key]
    for name in ("mean", "std", "min", "max", "q01", "q99"):
        assert name in stats, (key, name, sorted(stats))
print("lerobot", ds.num_episodes, "episodes,", ds.num_frames, "frames: item", index, "ok")
