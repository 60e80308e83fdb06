"""Reads flywheel's exports with independent readers and checks them.
Usage: check_exports.py mcap FILE EPISODES FRAMES H W raw|compressed
       check_exports.py lerobot DIR EPISODES ROWS H W
FRAMES counts every frame (an episode's terminal frame too), ROWS the transitions: LeRobot's
rows, each with the action taken; neither format has an action at a terminal frame."""
import io
import json
import sys

kind, path = sys.argv[1], sys.argv[2]
episodes, frames, h, w = (int(x) for x in sys.argv[3:7])

if kind == "mcap":
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    images = sys.argv[7]
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        f.seek(0)
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=["/camera"]):
            if images == "raw":
                assert schema.name == "foxglove.RawImage", schema.name
                assert (decoded.width, decoded.height, decoded.encoding) == (w, h, "rgb8")
                assert len(decoded.data) == w * h * 3
            else:
                from PIL import Image
                assert schema.name == "foxglove.CompressedImage", schema.name
                assert decoded.format == "png"
                assert Image.open(io.BytesIO(decoded.data)).size == (w, h)
            assert decoded.timestamp.ToNanoseconds() == message.log_time
        f.seek(0)
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(topics=["/action"]):
            assert channel.message_encoding == "json"
            body = json.loads(message.data)
            assert len(body["action"]) == len(body["names"])
    assert counts["/camera"] == frames, counts
    assert counts["/action"] == frames - episodes and counts["/reward"] == frames, counts
    assert counts["/episode"] == episodes, counts
else:
    import pyarrow.parquet as pq
    from PIL import Image

    info = json.load(open(f"{path}/meta/info.json"))
    assert info["codebase_version"] == "v3.0"
    assert info["total_episodes"] == episodes and info["total_frames"] == frames, info
    assert info["features"]["observation.image"] == {
        "dtype": "image", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
    data = pq.read_table(f"{path}/data/chunk-000/file-000.parquet")
    for name in info["features"]:
        assert name in data.column_names, (name, data.column_names)
    assert data.num_rows == frames
    assert data.column("index").to_pylist() == list(range(frames))
    image = data.column("observation.image")[0].as_py()
    assert Image.open(io.BytesIO(image["bytes"])).size == (w, h)
    assert len(data.column("action")[0].as_py()) == info["features"]["action"]["shape"][0]
    eps = pq.read_table(f"{path}/meta/episodes/chunk-000/file-000.parquet")
    assert eps.num_rows == episodes and sum(eps.column("length").to_pylist()) == frames
    ends = eps.column("dataset_to_index").to_pylist()
    assert ends[-1] == frames
    # Each episode's last row is done (the terminal frame is no row), and no other is.
    done = data.column("next.done").to_pylist()
    assert [i + 1 for i, d in enumerate(done) if d] == ends, (done, ends)
    tasks = pq.read_table(f"{path}/meta/tasks.parquet")
    assert tasks.column_names == ["task_index", "task"]
    # LeRobotDataset's reads: pandas.read_parquet(tasks) is indexed by the task string, and an
    # item's task is tasks.iloc[task_index].name.
    import pandas as pd

    frame = pd.read_parquet(f"{path}/meta/tasks.parquet")
    names = tasks.column("task").to_pylist()
    assert list(frame.columns) == ["task_index"], list(frame.columns)
    for i, row in enumerate(data.column("task_index").to_pylist()[:3]):
        assert isinstance(frame.iloc[row].name, str) and frame.iloc[row].name == names[row], (
            frame.iloc[row].name, names)
    # meta/stats.json as LeRobot's compute_stats writes it: every key its normaliser reads
    # (MEAN_STD, MIN_MAX, QUANTILES), images per channel in [0, 1] shaped [3, 1, 1].
    import numpy as np

    stats = json.load(open(f"{path}/meta/stats.json"))
    keys = {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    for name in ["action", "observation.state", "observation.image"]:
        assert set(stats[name]) == keys, (name, sorted(stats[name]))
        # Over exactly the rows LeRobot loads.
        assert stats[name]["count"] == [frames], (name, stats[name]["count"])
    dims = info["features"]["action"]["shape"][0]
    for key in keys - {"count"}:
        assert np.array(stats["action"][key]).shape == (dims,), key
        assert np.array(stats["observation.image"][key]).shape == (3, 1, 1), key
    image = np.array(stats["observation.image"]["mean"])
    assert ((0 <= image) & (image <= 1)).all()
    assert np.all(np.array(stats["action"]["q01"]) <= np.array(stats["action"]["q99"]))
    # The pixel mean in stats agrees with the frames themselves.
    pixels = np.stack([np.asarray(Image.open(io.BytesIO(data.column("observation.image")[i].as_py()["bytes"])))
                       for i in range(frames)]) / 255.0
    assert np.allclose(pixels.mean(axis=(0, 1, 2)), image.reshape(3), atol=1e-6), (
        pixels.mean(axis=(0, 1, 2)), image)
print("ok", flush=True)
# Skip the interpreter's teardown: under load, pyarrow's thread pool has aborted there
# ("terminate called without an active exception") after every check had passed.
import os  # noqa: E402

os._exit(0)
