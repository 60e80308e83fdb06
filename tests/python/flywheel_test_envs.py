"""Small Gymnasium environments that misbehave on purpose, for flywheel's bridge tests.

A point on a plane, drawn as a dot: it steps well until the step its kwargs name, and then
raises, dies, hangs or draws a frame of the wrong size. Importing this module registers them
(`gym: flywheel_test_envs:Faulty-v0` in a pipeline).
"""

import os
import time

import gymnasium as gym
import numpy as np


class Faulty(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, fault="none", at=3, size=16, render_mode="rgb_array"):
        self.fault, self.at, self.size = fault, at, size
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.pos = np.zeros(2, np.float32)
        self.t = 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-0.5, 0.5, 2).astype(np.float32)
        self.t = 0
        return self.pos.copy(), {}

    def step(self, action):
        self.t += 1
        if self.t == self.at:
            if self.fault == "raise":
                raise RuntimeError("the arm left the table")
            if self.fault == "die":
                os._exit(3)
            if self.fault == "hang":
                time.sleep(3600)
        self.pos = np.clip(self.pos + 0.1 * np.asarray(action, np.float32), -1, 1)
        success = bool(np.linalg.norm(self.pos) < 0.1)
        return self.pos.copy(), float(success), False, False, {"success": success}

    def render(self):
        size = self.size
        if self.fault == "frame" and self.t >= self.at:
            size = self.size // 2
        img = np.zeros((size, size, 3), np.uint8)
        x, y = ((self.pos + 1) / 2 * (size - 1)).astype(int)
        img[y, x] = 255
        return img


gym.register(id="Faulty-v0", entry_point=Faulty)
