"""Scripted demonstrations for ALOHA the way ACT made its sim datasets.

1. An end-effector (mocap) waypoint policy runs in gym-aloha's end-effector
   scene (`bimanual_viperx_end_effector_<task>.xml`): each arm's gripper pose
   follows waypoints (position, wxyz quaternion, gripper 0 closed … 1 open),
   interpolated linearly per step; MuJoCo's weld solves the arms' kinematics.
2. The joints it produced are the demonstration: the action at step t is the
   14 joint positions the end-effector episode reached after step t, with the
   gripper entries replaced by the scripted gripper commands.
3. Those actions are replayed in the joint-controlled env (`AlohaSim`) from the
   same seed (the same object pose); only replays that succeed are kept.

gym-aloha disables its end-effector envs and samples their object pose from
numpy's global generator; here the scene is built through dm_control's
`control.Environment` and the pose comes from the episode seed. Under mujoco
3.8 the mocap weld is too soft for the grasp (the gripper lags and the cube
slips): its solver impedance is raised to [0.9, 0.95, 0.001].

Waypoints (transfer-cube): the right gripper pitches down 60°, descends on the
cube, closes, carries it to the meeting point; the left gripper comes in level,
closes on it at the meeting height (no lower: a lower meeting knocks the cube
out in replay), the right opens and withdraws. Per-episode style
(`style_rng`): waypoint times ±8 steps and positions ±5 mm, as different
demonstrators would.
"""

from __future__ import annotations

import os

import numpy as np

from gpi.tasks.aloha.env import HORIZON, SUCCESS_REWARD, check_task, object_pose

__all__ = ["Waypoint", "scripted_joint_actions", "transfer_cube_waypoints", "make_ee_env"]

WELD_SOLIMP = (0.9, 0.95, 0.001)
MEET = np.array([0.0, 0.5, 0.25])  # where the cube changes hands (m, world)

Waypoint = tuple  # (step, xyz (3,), quaternion wxyz (4,), gripper 0..1)


def _quat(axis, degrees: float) -> np.ndarray:
    half = np.deg2rad(degrees) / 2.0
    return np.r_[np.cos(half), np.sin(half) * np.asarray(axis, float)]


LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
PITCH_DOWN_RIGHT = _quat([0, 1, 0], -60.0)  # the right gripper points −x; tilt it down


def transfer_cube_waypoints(cube: np.ndarray, left0: np.ndarray, right0: np.ndarray,
                            style_rng: np.random.Generator | None = None):  # fmt: skip
    """(left, right) waypoint lists for the cube at `cube` (xyz), from the grippers'
    start poses left0 / right0 (xyz + wxyz)."""
    rng = style_rng
    dt = (lambda: int(rng.integers(-8, 9))) if rng is not None else (lambda: 0)
    dp = (lambda: rng.uniform(-0.005, 0.005, 3)) if rng is not None else (lambda: np.zeros(3))
    c = np.asarray(cube, float)
    grasp = c + [0.0, 0.0, -0.015] + dp()
    t_grasp, t_meet, t_close = 130 + dt(), 220 + dt(), 290 + dt()
    right = [
        (0, right0[:3], right0[3:], 0.0),
        (90 + dt(), c + [0.0, 0.0, 0.08] + dp(), PITCH_DOWN_RIGHT, 1.0),
        (t_grasp, grasp, PITCH_DOWN_RIGHT, 1.0),
        (t_grasp + 40, grasp, PITCH_DOWN_RIGHT, 0.0),
        (t_meet - 20, MEET + [0.05, 0.0, 0.0], LEVEL, 0.0),
        (t_meet, MEET, LEVEL, 0.0),
        (t_close + 20, MEET, LEVEL, 0.0),
        (t_close + 70, MEET + [0.1, 0.0, 0.0], LEVEL, 1.0),
        (HORIZON, MEET + [0.1, 0.0, 0.0], LEVEL, 1.0),
    ]
    left_meet = MEET + [-0.02, 0.0, 0.0] + dp()
    left = [
        (0, left0[:3], left0[3:], 0.0),
        (120 + dt(), MEET + [-0.1, 0.0, 0.0], LEVEL, 1.0),
        (t_close - 30, left_meet, LEVEL, 1.0),
        (t_close + 20, left_meet, LEVEL, 0.0),
        (t_close + 70, MEET + [-0.1, 0.0, 0.0], LEVEL, 0.0),
        (HORIZON, MEET + [-0.1, 0.0, 0.0], LEVEL, 0.0),
    ]
    return left, right


def _at(waypoints, t: float) -> np.ndarray:
    """The pose and gripper (8,) at step t: linear between waypoints, quaternion
    normalised (nlerp), held after the last."""
    for (t0, p0, q0, g0), (t1, p1, q1, g1) in zip(waypoints, waypoints[1:]):
        if t0 <= t <= t1:
            s = (t - t0) / max(t1 - t0, 1)
            q = (1 - s) * np.asarray(q0, float) + s * np.asarray(q1, float)
            p = (1 - s) * np.asarray(p0, float) + s * np.asarray(p1, float)
            return np.r_[p, q / np.linalg.norm(q), (1 - s) * g0 + s * g1]
    _, p, q, g = waypoints[-1]
    return np.r_[p, q, g]


def make_ee_env(task: str, seed: int):
    """gym-aloha's end-effector scene for `task` with the objects placed by `seed`
    (the same placement `AlohaSim.reset(seed)` makes), the stiffer weld."""
    check_task(task)
    if task != "transfer-cube":
        raise NotImplementedError(f"scripted expert for {task!r}: not built yet")
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dm_control import mujoco
    from dm_control.rl import control
    from gym_aloha.constants import ASSETS_DIR, DT
    from gym_aloha.tasks.sim_end_effector import TransferCubeEndEffectorTask

    pose = object_pose(task, seed)

    class Task(TransferCubeEndEffectorTask):
        def initialize_episode(self, physics):
            self.initialize_robots(physics)
            start = physics.model.jnt_qposadr[physics.model.name2id("red_box_joint", "joint")]
            physics.data.qpos[start : start + 7] = pose
            super(TransferCubeEndEffectorTask, self).initialize_episode(physics)

        def get_observation(self, physics):
            return {"qpos": self.get_qpos(physics)}

    xml = ASSETS_DIR / "bimanual_viperx_end_effector_transfer_cube.xml"
    physics = mujoco.Physics.from_xml_path(str(xml))
    physics.model.eq_solimp[:, :3] = WELD_SOLIMP
    return control.Environment(physics, Task(), float("inf"), control_timestep=DT,
                               n_sub_steps=None, flat_observation=False)  # fmt: skip


def scripted_joint_actions(task: str, seed: int, style_rng: np.random.Generator | None = None,
                           steps: int = HORIZON) -> tuple[np.ndarray, float]:  # fmt: skip
    """The joint-space demonstration of one scripted end-effector episode: actions
    (steps, 14) and the end-effector episode's own best reward."""
    env = make_ee_env(task, seed)
    env.reset()
    data = env.physics.data
    left0 = np.r_[data.mocap_pos[0], data.mocap_quat[0]].copy()
    right0 = np.r_[data.mocap_pos[1], data.mocap_quat[1]].copy()
    cube = object_pose(task, seed)[:3]
    left, right = transfer_cube_waypoints(cube, left0, right0, style_rng)
    actions, best = np.empty((steps, 14)), 0.0
    for t in range(steps):
        ee_l, ee_r = _at(left, t), _at(right, t)
        ts = env.step(np.r_[ee_l, ee_r])
        best = max(best, float(ts.reward or 0.0))
        actions[t] = ts.observation["qpos"]  # the joints reached after this step
        actions[t, 6], actions[t, 13] = ee_l[7], ee_r[7]  # the scripted gripper commands
    return actions, best


def replay(task: str, seed: int, actions: np.ndarray, cameras=(), size=(240, 320)) -> dict:
    """Replay joint actions in `AlohaSim` from `seed`: per-step qpos, qvel, env_state,
    images (the observation each action was taken at), rewards and success."""
    from gpi.tasks.aloha.env import make_aloha_env

    env = make_aloha_env(task, cameras=cameras, size=size)
    obs = env.reset(seed)
    rec = {"qpos": [], "qvel": [], "env_state": [], "reward": [],
           "images": {c: [] for c in cameras}}  # fmt: skip
    for a in actions:
        for k in ("qpos", "qvel", "env_state"):
            rec[k].append(obs[k])
        for c in cameras:
            rec["images"][c].append(obs["images"][c])
        obs, r = env.step(a)
        rec["reward"].append(r)
    out = {k: np.asarray(v) for k, v in rec.items() if k != "images"}
    out["images"] = {c: np.asarray(v, np.uint8) for c, v in rec["images"].items()}
    out["success"] = bool((out["reward"] >= SUCCESS_REWARD).any())
    return out
