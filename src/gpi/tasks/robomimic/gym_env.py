"""robomimic's tasks as Gymnasium envs, for declared policies (`gpi eval env:…`).

Importing this module registers `gpi_robomimic/Lift-v0`, `gpi_robomimic/Can-v0` and
`gpi_robomimic/Square-v0`: the robosuite env of `env.py` (robomimic's low-dim
settings, OSC_POSE delta actions in [−1, 1], 20 Hz) with its seed rule
(`reset_to_seed`: seed s sets the env's own generator), the low-dim state
[eef position, eef quaternion (xyzw), fingers, object-state] as a flat observation,
success `env._check_success()` (the episode terminates there; info["is_success"]),
reward 1 on success, else 0. The step limit is the protocols' (400).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from gpi.tasks.robomimic.env import (
    ROBOMIMIC_ENVS,
    low_dim_obs,
    make_robomimic_env,
    reset_to_seed,
)

__all__ = ["RobomimicGymEnv", "GYM_IDS"]

GYM_IDS = {task: f"gpi_robomimic/{name}-v0" for task, name in
           (("lift", "Lift"), ("can", "Can"), ("square", "Square"))}  # fmt: skip


class RobomimicGymEnv(gym.Env):
    """One robomimic task under Gymnasium's API (see the module doc); render_mode
    "rgb_array": the agentview camera (256²), rendered with every step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str, render_mode: str | None = None):
        if task not in ROBOMIMIC_ENVS:
            raise ValueError(f"task: expected one of {sorted(ROBOMIMIC_ENVS)}, got {task!r}")
        self.task, self.render_mode = task, render_mode
        self.env = make_robomimic_env(task, render=render_mode == "rgb_array")
        obs = low_dim_obs(self.env.reset())
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, obs.shape, np.float64)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (7,), np.float64)
        self._obs: dict = {}

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        s = int(self.np_random.integers(2**31)) if seed is None else int(seed)
        self._obs = reset_to_seed(self.env, s)
        return low_dim_obs(self._obs), {"is_success": False}

    def step(self, action):
        self._obs, _, _, _ = self.env.step(np.asarray(action, np.float64))
        success = bool(self.env._check_success())
        return low_dim_obs(self._obs), float(success), success, False, {"is_success": success}

    def render(self):
        # robosuite's offscreen images are upside down (OpenGL's origin)
        image = self._obs.get("agentview_image")
        return None if image is None else np.ascontiguousarray(image[::-1])

    def close(self):
        self.env.close()


for _task, _id in GYM_IDS.items():
    if _id not in gym.registry:
        gym.register(_id, entry_point=RobomimicGymEnv, kwargs={"task": _task})
