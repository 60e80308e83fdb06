"""Loads a LeRobot export with the real `lerobot` package, offline, as a user would, and checks
what LeRobotDataset gives back. Usage: check_lerobot_load.py DIR EPISODES INDEX TASK R G
ACTION...: the dataset has EPISODES episodes; item INDEX (over the whole dataset) has task
string TASK, its image's top-left pixel is (R, G, _) in 0-255, and its action is ACTION.
Then LeRobot's delete_episodes, split_dataset and merge_datasets, each result reloaded with
its stats. Needs `pip install lerobot` (torch): the default test environment does not carry
it."""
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
# Every row is a transition: the stats count exactly the rows LeRobot loads, and an action
# chunk past an episode's last row is padding (`action_is_pad`), not a zero action.
for key in ("action", "observation.image", "observation.state"):
    assert int(np.asarray(ds.meta.stats[key]["count"]).sum()) == ds.num_frames, (key, ds.num_frames)
chunked = LeRobotDataset("local/flywheel", root=root, delta_timestamps={"action": [0.0, 1.0 / ds.fps]})
last = int(ds.meta.episodes["dataset_to_index"][0]) - 1
pad = chunked[last]["action_is_pad"].tolist()
assert pad == [False, True], pad


def reloaded(path, episodes):
    """A dataset LeRobot's tools wrote, loaded afresh: its stats intact and over its rows."""
    d = LeRobotDataset("local/edited", root=path)
    assert d.num_episodes == episodes, (path, d.num_episodes)
    for key in ("action", "observation.image", "observation.state"):
        stats = d.meta.stats.get(key)
        assert stats is not None, (path, key, sorted(d.meta.stats))
        for name in ("mean", "std", "min", "max", "q01", "q99"):
            assert name in stats, (path, key, name)
        assert int(np.asarray(stats["count"]).sum()) == d.num_frames, (path, key)
    d[0]
    return d


# LeRobot's own editing tools keep the stats (they aggregate meta/episodes' stats/*).
import tempfile
from pathlib import Path

from lerobot.datasets.dataset_tools import delete_episodes, merge_datasets, split_dataset

out = Path(tempfile.mkdtemp())
n = ds.num_episodes
reloaded(delete_episodes(ds, [0], output_dir=out / "deleted", repo_id="local/deleted").root, n - 1)
parts = split_dataset(ds, {"first": [0], "rest": list(range(1, n))}, output_dir=out / "split")
first, rest = (reloaded(parts[k].root, m) for k, m in (("first", 1), ("rest", n - 1)))
reloaded(merge_datasets([first, rest], "local/merged", output_dir=out / "merged").root, n)
print("lerobot", ds.num_episodes, "episodes,", ds.num_frames, "frames: item", index, "ok;",
      "delete_episodes, split_dataset and merge_datasets keep the stats")
