"""Writes a ROS 2 bag (MCAP, ros2msg schemas, CDR) with the independent `mcap-ros2-support`
writer, for the ingest tests. Usage: make_ros2_bag.py OUT.mcap raw|compressed, or
make_ros2_bag.py OUT_DIR bag: the raw bag as `ros2 bag record` leaves a split recording, a
directory with `metadata.yaml` and one MCAP file per episode; or make_ros2_bag.py OUT.mcap
late: the raw bag with every message but the camera's logged 3 ms after the frame it belongs
to (a camera frame is the first message of the bag).

Two episodes of 2 s each, 3 s apart: a camera at 10 Hz (12x16; frame k has red = 10 k, green
= 100 + episode, blue 200) and /joint_states at 50 Hz with position = [t, -t] (t in seconds
since the bag started) and names j0, j1. Also /cmd_vel (Twist) and /gripper
(Float32MultiArray, data [k, 2 k, 0.5]) at 10 Hz, and /arm_command at 10 Hz, a message type
no library knows (`my_robot_msgs/msg/ArmCommand`, its definition in the bag only): header,
target [k / 10, -k / 10, 0.5], gripper k / 4, closed (k odd), label "go", offset (1, 2, 3),
extra [k, -k]."""
import io
import os
import sys

from mcap_ros2.writer import Writer
from PIL import Image

SEP = "=" * 80
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id"
IMAGE = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    f"uint8 is_bigendian\nuint32 step\nuint8[] data\n{SEP}\n{HEADER}\n{SEP}\n{TIME}"
)
COMPRESSED = f"std_msgs/Header header\nstring format\nuint8[] data\n{SEP}\n{HEADER}\n{SEP}\n{TIME}"
JOINTS = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    f"float64[] effort\n{SEP}\n{HEADER}\n{SEP}\n{TIME}"
)
TWIST = (
    f"Vector3 linear\nVector3 angular\n{SEP}\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z"
)
MULTI = (
    f"MultiArrayLayout layout\nfloat32[] data\n{SEP}\nMSG: std_msgs/MultiArrayLayout\n"
    f"MultiArrayDimension[] dim\nuint32 data_offset\n{SEP}\nMSG: std_msgs/MultiArrayDimension\n"
    "string label\nuint32 size\nuint32 stride"
)
ARM = (
    "# A robot's own command.\nint8 MODE_POSITION=1\nstd_msgs/Header header\nfloat64[3] target\n"
    "float32 gripper\nbool closed\nstring label\ngeometry_msgs/Vector3 offset\nint16[] extra\n"
    f"{SEP}\n{HEADER}\n{SEP}\n{TIME}\n{SEP}\nMSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z"
)
H, W = 12, 16

out, kind = sys.argv[1], sys.argv[2]


def header(ns):
    return {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "camera"}


def write(f, kind, episodes):
    writer = Writer(output=f)
    late = 3_000_000 if kind == "late" else 0
    if kind in ("raw", "late"):
        image_schema = writer.register_msgdef("sensor_msgs/msg/Image", IMAGE)
    else:
        image_schema = writer.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
    joints = writer.register_msgdef("sensor_msgs/msg/JointState", JOINTS)
    twist = writer.register_msgdef("geometry_msgs/msg/Twist", TWIST)
    multi = writer.register_msgdef("std_msgs/msg/Float32MultiArray", MULTI)
    arm = writer.register_msgdef("my_robot_msgs/msg/ArmCommand", ARM)
    for episode in episodes:
        start = episode * 5 * 10**9
        for k in range(20):
            ns = start + k * 100_000_000
            pixel = bytes([10 * k, 100 + episode, 200])
            raw = pixel * (H * W)
            if kind in ("raw", "late"):
                msg = {"header": header(ns), "height": H, "width": W, "encoding": "rgb8",
                       "is_bigendian": 0, "step": W * 3, "data": raw}
            else:
                buf = io.BytesIO()
                Image.frombytes("RGB", (W, H), raw).save(buf, format="PNG")
                msg = {"header": header(ns), "format": "png", "data": buf.getvalue()}
            writer.write_message("/camera/image", image_schema, msg, log_time=ns, publish_time=ns)
            ns += late
            writer.write_message("/cmd_vel", twist,
                                 {"linear": {"x": k / 10, "y": 0.0, "z": 0.0},
                                  "angular": {"x": 0.0, "y": 0.0, "z": -k / 10}},
                                 log_time=ns, publish_time=ns)
            writer.write_message("/gripper", multi,
                                 {"layout": {"dim": [{"label": "g", "size": 3, "stride": 3}], "data_offset": 0},
                                  "data": [float(k), 2.0 * k, 0.5]},
                                 log_time=ns, publish_time=ns)
            writer.write_message("/arm_command", arm,
                                 {"header": header(ns), "target": [k / 10, -k / 10, 0.5],
                                  "gripper": k / 4, "closed": k % 2 == 1, "label": "go",
                                  "offset": {"x": 1.0, "y": 2.0, "z": 3.0}, "extra": [k, -k]},
                                 log_time=ns, publish_time=ns)
        for k in range(100):
            ns = start + k * 20_000_000 + late
            t = ns / 1e9
            writer.write_message("/joint_states", joints,
                                 {"header": header(ns), "name": ["j0", "j1"], "position": [t, -t],
                                  "velocity": [1.0, -1.0], "effort": []},
                                 log_time=ns, publish_time=ns)
    writer.finish()


METADATA = """rosbag2_bagfile_information:
  version: 5
  storage_identifier: mcap
  duration:
    nanoseconds: 6980000000
  starting_time:
    nanoseconds_since_epoch: 0
  message_count: 320
  topics_with_message_count: []
  compression_format: ""
  compression_mode: ""
  relative_file_paths:
%s
  files: []
"""

if kind == "bag":
    os.makedirs(out, exist_ok=True)
    name = os.path.basename(os.path.normpath(out))
    files = [f"{name}_{i}.mcap" for i in range(2)]
    for i, file in enumerate(files):
        with open(os.path.join(out, file), "wb") as f:
            write(f, "raw", [i])
    with open(os.path.join(out, "metadata.yaml"), "w") as f:
        f.write(METADATA % "\n".join(f"    - {file}" for file in files))
else:
    with open(out, "wb") as f:
        write(f, kind, [0, 1])
