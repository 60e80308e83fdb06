# flywheel's Gymnasium worker: environments behind a small binary protocol.
#
# Started by flywheel (`sim::gym`) as `python3 -c BOOTSTRAP <task JSON>`, BOOTSTRAP running this
# file's text from the environment; it never runs on its own. stdin (a socket) carries
# requests, a duplicate of the original stdout (a pipe) carries replies, and fd 1 is pointed
# at stderr so that whatever the environment prints cannot corrupt the protocol.
#
# Every message is a tag byte, a little-endian u32 length and that many payload bytes.
#   worker -> flywheel  H  JSON: the handshake (action bounds, state size, package versions)
#                       O  an observation (below)
#                       E  UTF-8: the Python exception's last line; the worker then exits
#   flywheel -> worker  R  u32 slot, u64 seed: reset slot's environment to this seed's episode
#                       S  u32 slot, f32 x action_dim: one flywheel step there
#                          (action_repeat environment steps)
#                       Q  (empty): exit
# A worker holds one environment per slot (made on first use; slot 0 at start), so one process
# can run several episodes side by side for vectorised rollouts. Replies come in request order,
# so requests may be sent ahead of their replies.
# An observation: u8 flags (1 terminated, 2 truncated, 4 success), f32 reward, u32 n + n f32
# state, u32 m + m f32 expert action (m = 0 without an expert), u32 height, u32 width, then
# height x width x 3 bytes of RGB, row-major.

import importlib
import json
import os
import struct
import sys
import traceback

PROTO_IN = os.fdopen(os.dup(0), "rb", buffering=0)
PROTO_OUT = os.fdopen(os.dup(1), "wb", buffering=0)
os.dup2(2, 1)
sys.stdout = sys.stderr


def send(tag, payload=b""):
    PROTO_OUT.write(tag + struct.pack("<I", len(payload)) + payload)


def fail(exc):
    traceback.print_exception(exc, file=sys.stderr)
    line = traceback.format_exception_only(exc)[-1].strip()
    try:
        send(b"E", line.encode("utf-8", "replace"))
    finally:
        sys.exit(1)


def read_exact(n):
    buf = bytearray()
    while len(buf) < n:
        chunk = PROTO_IN.read(n - len(buf))
        if not chunk:
            sys.exit(0)
        buf += chunk
    return bytes(buf)


def load_attr(path):
    module, _, attr = path.partition(":")
    if not attr:
        raise ValueError(f"`{path}` is not of the form module:Name")
    obj = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def versions(modules):
    from importlib import metadata

    by_module = metadata.packages_distributions()
    found = {"python": ".".join(map(str, sys.version_info[:3]))}
    for module in modules:
        top = module.split(".")[0]
        if top not in sys.modules:
            continue
        for dist in by_module.get(top, []):
            try:
                found[dist] = metadata.version(dist)
            except metadata.PackageNotFoundError:
                pass
    return dict(sorted(found.items()))


class FastMujoco:
    """Frames straight from MuJoCo at the frame size, without the default renderer's shadows,
    reflections, skybox and multisampling into a 640x480 buffer (10x faster on a CPU)."""

    def __init__(self, env, size, camera):
        import mujoco

        self.mujoco = mujoco
        self.model, self.data = env.model, env.data
        self.model.vis.quality.offsamples = 0
        self.renderer = mujoco.Renderer(self.model, size, size)
        self.camera = camera if camera is not None else -1
        if isinstance(camera, str):
            if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
                raise ValueError(f"the model has no camera `{camera}`")
        elif isinstance(camera, dict):
            free = mujoco.MjvCamera()
            free.type = mujoco.mjtCamera.mjCAMERA_FREE
            free.lookat[:] = camera["lookat"]
            free.distance = camera["distance"]
            free.azimuth = camera["azimuth"]
            free.elevation = camera["elevation"]
            self.camera = free

    def __call__(self):
        flags = self.mujoco.mjtRndFlag
        self.renderer.update_scene(self.data, camera=self.camera)
        for flag in (flags.mjRND_SHADOW, flags.mjRND_REFLECTION, flags.mjRND_SKYBOX):
            self.renderer.scene.flags[flag] = 0
        return self.renderer.render()


class Slot:
    """One environment of the task, with its renderer and expert."""

    def __init__(self, task, gym, np):
        self.np = np
        env_id = task["gym"]
        self.env = gym.make(env_id, **task.get("kwargs", {}))
        self.unwrapped = self.env.unwrapped
        for name, value in task.get("unwrapped_attrs", {}).items():
            if not hasattr(self.unwrapped, name):
                raise AttributeError(f"the environment has no attribute `{name}`")
            setattr(self.unwrapped, name, value)
        self.size = int(task["image_size"])
        self.repeat = int(task.get("action_repeat", 1))
        self.state_key = task.get("state_key")
        self.success_key = task.get("success_key", "success")
        self.seed_method = task.get("seed_method")
        flip = task.get("flip", "none")
        self.flip = {"none": (), "vertical": (0,), "horizontal": (1,), "both": (0, 1)}[flip]
        fast = task.get("render", "fast") == "fast"
        if fast and hasattr(self.unwrapped, "model") and hasattr(self.unwrapped, "data"):
            self.render = FastMujoco(self.unwrapped, self.size, task.get("camera"))
        else:
            self.render = self.env.render
        self.expert = load_attr(task["expert"])() if task.get("expert") else None
        self.obs = None

    def reset(self, seed):
        if self.seed_method:
            getattr(self.unwrapped, self.seed_method)(seed)
        self.obs, _ = self.env.reset(seed=seed)

    def state(self):
        obs = self.obs
        if self.state_key is not None:
            obs = obs[self.state_key]
        return self.np.asarray(obs, dtype=self.np.float32).reshape(-1)

    def frame(self):
        img = self.np.asarray(self.render())
        if img.ndim != 3 or img.shape[2] < 3:
            raise ValueError(f"the frame has shape {img.shape}, not (H, W, 3)")
        if self.flip:
            img = self.np.flip(img, self.flip)
        return self.np.ascontiguousarray(img[:, :, :3], dtype=self.np.uint8)

    def observation(self, flags, reward):
        np = self.np
        state = self.state()
        expert = b""
        n_expert = 0
        if self.expert is not None:
            action = np.asarray(self.expert.get_action(self.obs), dtype=np.float32).reshape(-1)
            expert = action.tobytes()
            n_expert = action.size
        frame = self.frame()
        h, w = frame.shape[:2]
        send(
            b"O",
            struct.pack("<Bf", flags, reward)
            + struct.pack("<I", state.size)
            + state.tobytes()
            + struct.pack("<I", n_expert)
            + expert
            + struct.pack("<II", h, w)
            + frame.tobytes(),
        )

    def step(self, action):
        total, flags = 0.0, 0
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            self.obs = obs
            total += float(reward)
            if info.get(self.success_key):
                flags |= 4
            if terminated:
                flags |= 1
            if truncated:
                flags |= 2
            if terminated or truncated:
                break
        self.observation(flags, total)


class Worker:
    def __init__(self, task):
        import gymnasium as gym
        import numpy as np

        self.gym, self.np, self.task = gym, np, task
        first = Slot(task, gym, np)
        self.slots = {0: first}
        space = first.env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"the action space is {space}, not a Box")
        self.action_dim = int(np.prod(space.shape))
        modules = ["gymnasium", "numpy", "mujoco", "pymunk", "pygame"]
        entry = getattr(gym.spec(task["gym"].split(":")[-1]), "entry_point", None)
        modules.append(entry if isinstance(entry, str) else getattr(entry, "__module__", ""))
        modules.append(type(first.unwrapped).__module__)
        if task.get("expert"):
            modules.append(task["expert"].split(":")[0])
        low = np.broadcast_to(space.low, space.shape).reshape(-1).astype(float)
        high = np.broadcast_to(space.high, space.shape).reshape(-1).astype(float)
        # One reset to learn the state's size and check the frame before anything runs.
        first.reset(0)
        state = first.state()
        frame = first.frame()
        fps = first.env.metadata.get("render_fps") or 10
        send(
            b"H",
            json.dumps(
                {
                    "action_low": low.tolist(),
                    "action_high": high.tolist(),
                    "state_dim": int(state.size),
                    "frame_shape": list(frame.shape),
                    "fps": float(fps) / first.repeat,
                    "versions": versions(modules),
                }
            ).encode(),
        )

    def slot(self, index):
        if index not in self.slots:
            self.slots[index] = Slot(self.task, self.gym, self.np)
        return self.slots[index]

    def serve(self):
        np = self.np
        while True:
            tag = read_exact(1)
            (n,) = struct.unpack("<I", read_exact(4))
            payload = read_exact(n)
            if tag == b"R":
                index, seed = struct.unpack("<IQ", payload)
                slot = self.slot(index)
                slot.reset(seed)
                slot.observation(0, 0.0)
            elif tag == b"S":
                (index,) = struct.unpack("<I", payload[:4])
                action = np.frombuffer(payload[4:], dtype="<f4").astype(np.float64)
                if action.size != self.action_dim:
                    raise ValueError(f"an action of {action.size} numbers, not {self.action_dim}")
                self.slot(index).step(action)
            elif tag == b"Q":
                return
            else:
                raise ValueError(f"unknown request {tag!r}")


def main():
    try:
        task = json.loads(sys.argv[1])
        worker = Worker(task)
        worker.serve()
    except SystemExit:
        raise
    except BaseException as exc:  # noqa: BLE001 - everything goes back to flywheel
        fail(exc)


main()
