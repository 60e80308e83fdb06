"""Writes a LeRobot-layout dataset with pyarrow, exactly as the format documents it, for the
ingest tests. Usage: make_lerobot.py OUT_DIR v2.1|v3.0 [video]

Three episodes of 5, 6 and 7 frames at 10 fps, 12x16 PNG frames in HF image structs
{bytes, path} (frame k of episode e: red 10 k, green 100 + e, blue 200), observation.state
[e, k], action [k / 10, -k / 10], next.success on the last frame of episodes 0 and 2, two
tasks. With `video`, the frames are mp4 files (H.264, encoded by imageio-ffmpeg's ffmpeg)
instead: one per episode (v2.1) or one for all episodes with per-episode time ranges (v3.0)."""
import io
import json
import os
import subprocess
import sys

import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

out, version = sys.argv[1], sys.argv[2]
video = len(sys.argv) > 3 and sys.argv[3] == "video"
H, W = 12, 16
LENGTHS = [5, 6, 7]
TASKS = ["push the block", "reach the goal"]
os.makedirs(f"{out}/meta", exist_ok=True)

image_type = pa.struct([("bytes", pa.binary()), ("path", pa.string())])


def episode_table(e, first_index):
    n = LENGTHS[e]
    images = []
    for k in range(n):
        buf = io.BytesIO()
        Image.frombytes("RGB", (W, H), bytes([10 * k, 100 + e, 200]) * (H * W)).save(buf, "PNG")
        images.append({"bytes": buf.getvalue(), "path": f"frame_{k:06d}.png"})
    return pa.table({
        "observation.image": pa.array(images, type=image_type),
        "observation.state": pa.array([[float(e), float(k)] for k in range(n)], type=pa.list_(pa.float32())),
        "action": pa.array([[k / 10, -k / 10] for k in range(n)], type=pa.list_(pa.float32())),
        "timestamp": pa.array([k / 10 for k in range(n)], type=pa.float32()),
        "frame_index": pa.array(range(n), type=pa.int64()),
        "episode_index": pa.array([e] * n, type=pa.int64()),
        "index": pa.array(range(first_index, first_index + n), type=pa.int64()),
        "task_index": pa.array([e % 2] * n, type=pa.int64()),
        "next.reward": pa.array([1.0 if (k == n - 1 and e != 1) else 0.0 for k in range(n)], type=pa.float32()),
        "next.done": pa.array([k == n - 1 for k in range(n)]),
        "next.success": pa.array([k == n - 1 and e != 1 for k in range(n)]),
    })


features = {
    "observation.image": {"dtype": "image", "shape": [H, W, 3], "names": ["height", "width", "channels"]},
    "observation.state": {"dtype": "float32", "shape": [2], "names": ["episode", "frame"]},
    "action": {"dtype": "float32", "shape": [2], "names": {"motors": ["m0", "m1"]}},
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
    "next.reward": {"dtype": "float32", "shape": [1], "names": None},
    "next.done": {"dtype": "bool", "shape": [1], "names": None},
    "next.success": {"dtype": "bool", "shape": [1], "names": None},
}
info = {
    "codebase_version": version, "robot_type": "test", "fps": 10,
    "total_episodes": len(LENGTHS), "total_frames": sum(LENGTHS), "total_tasks": len(TASKS),
    "chunks_size": 1000, "splits": {"train": f"0:{len(LENGTHS)}"}, "features": features,
}
tables, first = [], 0
for e in range(len(LENGTHS)):
    tables.append(episode_table(e, first))
    first += LENGTHS[e]


def encode_mp4(path, episodes):
    """Frames of `episodes`, back to back, as one H.264 file (lossless, a keyframe every 2)."""
    import imageio_ffmpeg

    os.makedirs(os.path.dirname(path), exist_ok=True)
    raw = b"".join(bytes([10 * k, 100 + e, 200]) * (H * W) for e in episodes for k in range(LENGTHS[e]))
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-y", "-f", "rawvideo",
                    "-pix_fmt", "rgb24", "-s", f"{W}x{H}", "-r", "10", "-i", "-", "-c:v", "libx264",
                    "-qp", "0", "-g", "2", "-pix_fmt", "yuv444p", path], input=raw, check=True)


if video:
    features["observation.image"]["dtype"] = "video"
    tables = [t.drop_columns(["observation.image"]) for t in tables]

if version == "v2.1":
    info["data_path"] = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
    info["video_path"] = None
    if video:
        info["video_path"] = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        for e in range(len(LENGTHS)):
            encode_mp4(f"{out}/videos/chunk-000/observation.image/episode_{e:06d}.mp4", [e])
    os.makedirs(f"{out}/data/chunk-000", exist_ok=True)
    for e, table in enumerate(tables):
        pq.write_table(table, f"{out}/data/chunk-000/episode_{e:06d}.parquet")
    with open(f"{out}/meta/episodes.jsonl", "w") as f:
        for e, n in enumerate(LENGTHS):
            f.write(json.dumps({"episode_index": e, "tasks": [TASKS[e % 2]], "length": n}) + "\n")
    with open(f"{out}/meta/tasks.jsonl", "w") as f:
        for i, t in enumerate(TASKS):
            f.write(json.dumps({"task_index": i, "task": t}) + "\n")
else:
    info["data_path"] = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    info["video_path"] = None
    os.makedirs(f"{out}/data/chunk-000", exist_ok=True)
    os.makedirs(f"{out}/meta/episodes/chunk-000", exist_ok=True)
    pq.write_table(pa.concat_tables(tables), f"{out}/data/chunk-000/file-000.parquet")
    starts = [sum(LENGTHS[:e]) for e in range(len(LENGTHS))]
    columns = {}
    if video:
        info["video_path"] = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        encode_mp4(f"{out}/videos/observation.image/chunk-000/file-000.mp4", range(len(LENGTHS)))
        key = "videos/observation.image"
        columns = {
            f"{key}/chunk_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
            f"{key}/file_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
            f"{key}/from_timestamp": pa.array([s / 10 for s in starts], type=pa.float64()),
            f"{key}/to_timestamp": pa.array([(s + n) / 10 for s, n in zip(starts, LENGTHS)], type=pa.float64()),
        }
    pq.write_table(pa.table({
        "episode_index": pa.array(range(len(LENGTHS)), type=pa.int64()),
        "tasks": pa.array([[TASKS[e % 2]] for e in range(len(LENGTHS))]),
        "length": pa.array(LENGTHS, type=pa.int64()),
        "data/chunk_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
        "data/file_index": pa.array([0] * len(LENGTHS), type=pa.int64()),
        "dataset_from_index": pa.array(starts, type=pa.int64()),
        "dataset_to_index": pa.array([s + n for s, n in zip(starts, LENGTHS)], type=pa.int64()),
        **columns,
    }), f"{out}/meta/episodes/chunk-000/file-000.parquet")
    # LeRobot writes tasks with pandas: the task strings are the index column.
    pq.write_table(pa.table({
        "task_index": pa.array(range(len(TASKS)), type=pa.int64()),
        "__index_level_0__": pa.array(TASKS),
    }), f"{out}/meta/tasks.parquet")
with open(f"{out}/meta/info.json", "w") as f:
    json.dump(info, f, indent=2)
