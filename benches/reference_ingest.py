"""The reference readers for `cargo bench --bench ingest`: decode every frame of the same
ROS 2 bag with mcap-ros2-support and of the same LeRobot dataset with pyarrow + PIL.
Usage: reference_ingest.py BAG LEROBOT_DIR. Prints `bag FRAMES SECONDS` and `lerobot FRAMES SECONDS`."""
import glob
import io
import sys
import time

import numpy as np
import pyarrow.parquet as pq
from mcap_ros2.reader import read_ros2_messages
from PIL import Image

bag, lerobot = sys.argv[1], sys.argv[2]

start = time.perf_counter()
frames = 0
for m in read_ros2_messages(bag, topics=["/camera/image"]):
    msg = m.ros_msg
    pixels = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.width, 3)
    frames += int(pixels.shape[0] > 0)
for m in read_ros2_messages(bag, topics=["/joint_states"]):
    list(m.ros_msg.position)
print("bag", frames, time.perf_counter() - start)

start = time.perf_counter()
frames = 0
for path in sorted(glob.glob(f"{lerobot}/data/*/*.parquet")):
    table = pq.read_table(path)
    for image in table.column("observation.image").to_pylist():
        np.asarray(Image.open(io.BytesIO(image["bytes"])).convert("RGB"))
        frames += 1
    table.column("action").to_pylist()
print("lerobot", frames, time.perf_counter() - start)
