"""ALOHA sim's state tasks as Gymnasium envs, for declared policies (`gpi eval env:…`).

Importing this module registers `gpi_aloha/TransferCube-v0` and
`gpi_aloha/Insertion-v0`: `AlohaSim` of `env.py` (gym-aloha's MJCF and task, 14
joint position targets at 50 Hz) with its seed rule (`reset(seed)`: the object
placement and the task's generator from the seed), the state [qpos (14), env_state
(7 per object: position, wxyz quaternion)] as a flat observation (privileged: the
objects' poses), reward the step reward / 4, success the reward reaching 4 (the
episode terminates there; info["is_success"]). gym-aloha's own ids observe pixels
only. The step limit is the protocols' (400).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from gpi.tasks.aloha.env import ALOHA_TASKS, SUCCESS_REWARD, make_aloha_env

__all__ = ["AlohaGymEnv", "GYM_IDS"]

GYM_IDS = {"transfer-cube": "gpi_aloha/TransferCube-v0", "insertion": "gpi_aloha/Insertion-v0"}


def _state(obs: dict) -> np.ndarray:
    return np.concatenate([np.asarray(obs["qpos"], np.float64),
                           np.asarray(obs["env_state"], np.float64)])  # fmt: skip


class AlohaGymEnv(gym.Env):
    """One ALOHA task under Gymnasium's API (see the module doc); render_mode
    "rgb_array": the top camera (240×320), rendered with every step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, task: str, render_mode: str | None = None):
        if task not in ALOHA_TASKS:
            raise ValueError(f"task: expected one of {sorted(ALOHA_TASKS)}, got {task!r}")
        self.task, self.render_mode = task, render_mode
        self.sim = make_aloha_env(task, cameras=("top",) if render_mode == "rgb_array" else ())
        self._obs = self.sim.reset(0)
        dim = _state(self._obs).size
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (dim,), np.float64)
        self.action_space = gym.spaces.Box(-np.inf, np.inf, (14,), np.float64)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        s = int(self.np_random.integers(2**31)) if seed is None else int(seed)
        self._obs = self.sim.reset(s)
        return _state(self._obs), {"is_success": False}

    def step(self, action):
        self._obs, reward = self.sim.step(np.asarray(action, np.float64))
        success = reward >= SUCCESS_REWARD
        info = {"is_success": success}
        return _state(self._obs), reward / SUCCESS_REWARD, success, False, info

    def render(self):
        return (self._obs.get("images") or {}).get("top")


for _task, _id in GYM_IDS.items():
    if _id not in gym.registry:
        gym.register(_id, entry_point=AlohaGymEnv, kwargs={"task": _task})
