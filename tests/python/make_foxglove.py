"""Writes a Foxglove recording with the independent writers (mcap-protobuf-support and the
foxglove-schemas-protobuf messages, plus a JSON channel), for the ingest tests.
Usage: make_foxglove.py OUT.mcap protobuf|json

One episode of 15 frames at 10 Hz on /camera: foxglove.CompressedImage (PNG, protobuf) or
foxglove.RawImage (JSON, base64 bgr8 pixels); /command: JSON {"action": [k / 10]}."""
import base64
import io
import json
import sys

from mcap.writer import Writer
from PIL import Image

H, W = 12, 16
out, kind = sys.argv[1], sys.argv[2]

with open(out, "wb") as f:
    if kind == "protobuf":
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
        from mcap_protobuf.writer import Writer as ProtobufWriter

        writer = ProtobufWriter(f)
        raw_writer = writer._writer  # the JSON command channel goes into the same file
    else:
        writer = None
        raw_writer = Writer(f)
        raw_writer.start(profile="", library="test")
    command_schema = raw_writer.register_schema(
        name="Command", encoding="jsonschema",
        data=json.dumps({"type": "object", "properties": {"action": {"type": "array"}}}).encode())
    command = raw_writer.register_channel(topic="/command", message_encoding="json", schema_id=command_schema)
    if kind == "json":
        raw_schema = raw_writer.register_schema(name="foxglove.RawImage", encoding="jsonschema",
                                                data=json.dumps({"type": "object"}).encode())
        camera = raw_writer.register_channel(topic="/camera", message_encoding="json", schema_id=raw_schema)
    for k in range(15):
        ns = 1_000_000_000 + k * 100_000_000
        rgb = bytes([10 * k, 100, 200]) * (H * W)
        if kind == "protobuf":
            buf = io.BytesIO()
            Image.frombytes("RGB", (W, H), rgb).save(buf, format="PNG")
            msg = CompressedImage(frame_id="cam", format="png", data=buf.getvalue())
            msg.timestamp.FromNanoseconds(ns)
            writer.write_message(topic="/camera", message=msg, log_time=ns, publish_time=ns)
        else:
            bgr = bytes([200, 100, 10 * k]) * (H * W)
            body = {"timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": "cam",
                    "width": W, "height": H, "encoding": "bgr8", "step": W * 3,
                    "data": base64.b64encode(bgr).decode()}
            raw_writer.add_message(channel_id=camera, log_time=ns, publish_time=ns,
                                   data=json.dumps(body).encode())
        raw_writer.add_message(channel_id=command, log_time=ns, publish_time=ns,
                               data=json.dumps({"action": [k / 10]}).encode())
    if writer is not None:
        writer.finish()
    else:
        raw_writer.finish()
