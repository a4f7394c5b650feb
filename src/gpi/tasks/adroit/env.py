"""The gymnasium-robotics Adroit envs: the task names, the env, its actuators' control ranges.

Needs the `adroit` extra (gymnasium-robotics, mujoco).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ADROIT_TASKS", "action_ranges", "make_adroit_env"]

ADROIT_TASKS = {
    "door": "AdroitHandDoor-v1",
    "hammer": "AdroitHandHammer-v1",
    "pen": "AdroitHandPen-v1",
    "relocate": "AdroitHandRelocate-v1",
}


def _check_task(task: str) -> None:
    if task not in ADROIT_TASKS:
        raise ValueError(f"task: expected one of {sorted(ADROIT_TASKS)}, got {task!r}")


def make_adroit_env(task: str, **kwargs):
    """The real gymnasium-robotics Adroit env of `task` (MuJoCo; headless)."""
    _check_task(task)
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(ADROIT_TASKS[task], **kwargs)


_RANGES: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def action_ranges(task: str) -> tuple[np.ndarray, np.ndarray]:
    """(mid, half-range) of each actuator's control range: the env maps an action
    a ∈ [−1, 1] to the joint target mid + a · half-range."""
    if task not in _RANGES:
        env = make_adroit_env(task)
        u = env.unwrapped
        _RANGES[task] = (np.array(u.act_mean, np.float64), np.array(u.act_rng, np.float64))
        env.close()
    return _RANGES[task]
