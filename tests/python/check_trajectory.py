"""Reads a flywheel trajectory table with pyarrow, an independent reader, and checks the
documented columns (schemas/trajectory.md). Usage: check_trajectory.py FILE ROWS"""
import json
import sys

import pyarrow as pa
import pyarrow.parquet as pq

path, rows = sys.argv[1], int(sys.argv[2])
table = pq.read_table(path)
expected = {
    "episode_index": pa.int64(),
    "frame_index": pa.int64(),
    "index": pa.int64(),
    "timestamp": pa.float32(),
    "task": pa.string(),
    "task_index": pa.int64(),
    "next.reward": pa.float32(),
    "next.done": pa.bool_(),
    "next.success": pa.bool_(),
    "is_terminal": pa.bool_(),
    "policy": pa.string(),
    "episode_seed": pa.uint64(),
}
for name, dtype in expected.items():
    assert table.schema.field(name).type == dtype, (name, table.schema.field(name).type)
meta = json.loads(table.schema.metadata[b"flywheel.trajectory"])
pixels = meta["image_height"] * meta["image_width"] * 3


def fixed_list(name, value_type, size):
    t = table.schema.field(name).type
    assert pa.types.is_fixed_size_list(t), (name, t)
    assert t.value_type == value_type and t.list_size == size, (name, t)


if meta["image_encoding"] == "raw":
    fixed_list("observation.image", pa.uint8(), pixels)
    first = table.column("observation.image")[0].as_py()
    assert len(first) == pixels and max(first) > min(first), "a blank frame"
else:
    assert table.schema.field("observation.image").type == pa.binary()
    assert table.column("observation.image")[0].as_py()[:8] == b"\x89PNG\r\n\x1a\n"
fixed_list("observation.state", pa.float32(), len(meta["state_names"]))
fixed_list("action", pa.float32(), len(meta["action_names"]))
assert table.num_rows == rows, (table.num_rows, rows)
index = table.column("index").to_pylist()
assert index == list(range(rows)), "index is not 0..rows"
terminal = table.column("is_terminal").to_pylist()
episodes = table.column("episode_index").to_pylist()
assert sum(terminal) == len(set(episodes)), "one terminal row per episode"
print(f"pyarrow read {rows} rows, {len(set(episodes))} episodes, columns ok")
