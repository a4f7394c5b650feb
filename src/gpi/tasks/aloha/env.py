"""gym-aloha's two tasks, built from its own MJCF and task classes.

`gym.make("gym_aloha/AlohaTransferCube-v0")` renders three 480×640 cameras on
every step (about 4 steps/s here) whatever the policy observes. `AlohaSim` builds
the same `dm_control` environment from gym-aloha's files and task classes (joint
position control, 50 Hz, its reward: 4 = success) and renders only the cameras
asked for, at the size asked for (none: ~3,000 steps/s). The physics is the same:
the same seed and actions give the same joint and object trajectories as the gym
env (tested).

Seed rule (`../shared/docs/protocols.md`): an episode seed s places the objects by
gym-aloha's own samplers, `sample_box_pose(s)` (transfer-cube) and
`sample_insertion_pose(s)` (insertion), each a `np.random.RandomState(s)`; the
gym env's `reset(seed=s)` does the same.
"""

from __future__ import annotations

import os

import numpy as np

from gpi.eval.results import summarise

__all__ = [
    "ALOHA_TASKS",
    "HORIZON",
    "REWARD_STAGES",
    "SUCCESS_REWARD",
    "AlohaSim",
    "check_task",
    "make_aloha_env",
    "object_pose",
    "restage",
    "stage_flags",
]

# our names → gym-aloha's
ALOHA_TASKS = {"transfer-cube": "transfer_cube", "insertion": "insertion"}
GYM_IDS = {"transfer-cube": "gym_aloha/AlohaTransferCube-v0",
           "insertion": "gym_aloha/AlohaInsertion-v0"}  # fmt: skip
# LeRobot's episode length (the registered limit is 300; insertion succeeds near 338)
HORIZON = 400
SUCCESS_REWARD = 4
# the env's reward stages under ACT's Table I names: an episode reached a stage when
# its largest step reward is at least the stage's value (4: success)
REWARD_STAGES = {
    "transfer-cube": (("touched", 1), ("lifted", 2), ("transferred", 4)),
    "insertion": (("grasped", 2), ("contact", 3), ("inserted", 4)),
}


def stage_flags(task: str, max_reward: float) -> dict[str, bool]:
    """`success_<stage>` for each of the task's reward stages, from the episode's
    largest step reward (the env's units, 0–4); `summarise` turns each into a rate."""
    return {f"success_{name}": bool(max_reward >= value) for name, value in REWARD_STAGES[task]}


def restage(results: dict) -> dict:
    """An ALOHA results dict with its stage flags and rates, derived from each episode's
    `max_reward` (recorded as a fraction of SUCCESS_REWARD): what a run records now,
    for files written before it did. Nothing else changes."""
    task = results["aloha_task"]
    per_episode = [
        {**e, **stage_flags(task, e["max_reward"] * SUCCESS_REWARD)} for e in results["per_episode"]
    ]
    summary = summarise(per_episode)
    out = {}
    for key, value in results.items():  # the file's order, new rates before the episodes
        if key == "per_episode":
            out.update({k: v for k, v in summary.items() if k not in results})
            value = per_episode
        out[key] = summary.get(key, value)
    return out


def check_task(task: str) -> None:
    if task not in ALOHA_TASKS:
        raise ValueError(f"task: expected one of {sorted(ALOHA_TASKS)}, got {task!r}")


def object_pose(task: str, seed: int) -> np.ndarray:
    """The objects' initial qpos (7 per object: position, wxyz quaternion) for seed."""
    from gym_aloha.utils import sample_box_pose, sample_insertion_pose

    check_task(task)
    if task == "transfer-cube":
        return sample_box_pose(int(seed))
    return np.concatenate(sample_insertion_pose(int(seed)))


def _task_class(task: str, cameras: tuple[str, ...], size: tuple[int, int]):
    from gym_aloha.tasks.sim import InsertionTask, TransferCubeTask

    base = TransferCubeTask if task == "transfer-cube" else InsertionTask

    class Task(base):
        def get_observation(self, physics):
            obs = {
                "qpos": self.get_qpos(physics),
                "qvel": self.get_qvel(physics),
                "env_state": self.get_env_state(physics),
                "images": {
                    c: physics.render(height=size[0], width=size[1], camera_id=c) for c in cameras
                },  # fmt: skip
            }
            return obs

    return Task


class AlohaSim:
    """One ALOHA task: `reset(seed)` → obs, `step(action)` → (obs, reward).

    obs: `qpos` (14), `qvel` (14), `env_state` (7 per object), `images` {camera:
    (H, W, 3) uint8} for the cameras asked for. Actions: 14 joint position
    targets (each arm's 6 joints, then its gripper, 0 closed … 1 open).
    """

    def __init__(self, task: str, cameras=(), size: tuple[int, int] = (240, 320)):
        check_task(task)
        # dm_control picks its GL backend when first imported: headless EGL here
        os.environ.setdefault("MUJOCO_GL", "egl")
        from dm_control import mujoco
        from dm_control.rl import control
        from gym_aloha.constants import ASSETS_DIR, DT

        self.task = task
        self.cameras = tuple(cameras)
        self.size = tuple(size)
        xml = ASSETS_DIR / f"bimanual_viperx_{ALOHA_TASKS[task]}.xml"
        physics = mujoco.Physics.from_xml_path(str(xml))
        self._env = control.Environment(
            physics, _task_class(task, self.cameras, self.size)(), float("inf"),
            control_timestep=DT, n_sub_steps=None, flat_observation=False,
        )  # fmt: skip

    @property
    def physics(self):
        return self._env.physics

    def reset(self, seed: int) -> dict:
        from gym_aloha.tasks.sim import BOX_POSE

        BOX_POSE[0] = object_pose(self.task, seed)  # read by the task's initialize_episode
        self._env.task._random = np.random.RandomState(int(seed))
        return dict(self._env.reset().observation)

    def step(self, action: np.ndarray) -> tuple[dict, float]:
        a = np.asarray(action, np.float64)
        if a.shape != (14,):
            raise ValueError(f"action: expected (14,) joint targets, got {a.shape}")
        ts = self._env.step(a)
        return dict(ts.observation), float(ts.reward or 0.0)


def make_aloha_env(task: str, cameras=(), size: tuple[int, int] = (240, 320)) -> AlohaSim:
    """The task's `AlohaSim`, rendering `cameras` (e.g. ("top",)) at `size` (H, W)."""
    return AlohaSim(task, cameras=cameras, size=size)
