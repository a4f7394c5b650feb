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

Waypoints. Transfer-cube: the right gripper pitches down 60°, descends on the
cube, closes, carries it to the meeting point; the left gripper comes in level,
closes on it at the meeting height (no lower: a lower meeting knocks the cube
out in replay), the right opens and withdraws. Insertion: each gripper pitches
down 60° toward the middle and picks its object (the peg 2.5 cm, the socket
1.3 cm above the sampled pose's height, where each rests), both lift to one
height, the left holds the socket still and the right pushes the peg along x
into it until it meets the pin. Per-episode style (`style_rng`): waypoint times
±8 steps and positions ±5 mm (insertion: ±2 mm across the push, the socket's
clearance is 8 mm), as different demonstrators would.
"""

from __future__ import annotations

import os

import numpy as np

from gpi.tasks.aloha.env import (
    HORIZON,
    SUCCESS_REWARD,
    check_task,
    make_aloha_env,
    object_pose,
)

__all__ = [
    "insertion_waypoints",
    "make_ee_env",
    "scripted_joint_actions",
    "transfer_cube_waypoints",
]

WELD_SOLIMP = (0.9, 0.95, 0.001)
MEET = np.array([0.0, 0.5, 0.25])  # where the cube changes hands (m, world)

# a waypoint: (step, xyz (3,), quaternion wxyz (4,), gripper 0 closed … 1 open)


def _quat(axis, degrees: float) -> np.ndarray:
    half = np.deg2rad(degrees) / 2.0
    return np.r_[np.cos(half), np.sin(half) * np.asarray(axis, float)]


LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
PITCH_DOWN_RIGHT = _quat([0, 1, 0], -60.0)  # the right gripper points −x; tilt it down
PITCH_DOWN_LEFT = _quat([0, 1, 0], 60.0)  # the left points +x
HOLD = np.array([-0.1, 0.5, 0.2])  # insertion: where the left holds the socket (mocap)


def _style(rng: np.random.Generator | None, dp: float):
    if rng is None:
        return (lambda: 0), (lambda: np.zeros(3))
    return (lambda: int(rng.integers(-8, 9))), (lambda: rng.uniform(-dp, dp, 3))


def transfer_cube_waypoints(cube: np.ndarray, left0: np.ndarray, right0: np.ndarray,
                            style_rng: np.random.Generator | None = None):  # fmt: skip
    """(left, right) waypoint lists for the cube at `cube` (xyz), from the grippers'
    start poses left0 / right0 (xyz + wxyz)."""
    dt, dp = _style(style_rng, 0.005)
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


def insertion_waypoints(
    peg: np.ndarray,
    socket: np.ndarray,
    left0: np.ndarray,
    right0: np.ndarray,
    style_rng: np.random.Generator | None = None,
):
    """(left, right) waypoint lists for the peg and the socket at these positions."""
    dt, dp = _style(style_rng, 0.002)
    p, s = np.asarray(peg, float), np.asarray(socket, float)
    t_grasp, t_lift = 130 + dt(), 230 + dt()
    grasp_r, grasp_l = p + [0.0, 0.0, -0.025] + dp(), s + [0.0, 0.0, -0.013] + dp()
    # the peg's centre 10 cm from the socket's: its end 2 cm inside, at the pin
    start, push = HOLD + [0.2, 0.0, -0.006] + dp(), HOLD + [0.085, 0.0, -0.006] + dp()
    right = [
        (0, right0[:3], right0[3:], 0.0),
        (90 + dt(), p + [0.0, 0.0, 0.08], PITCH_DOWN_RIGHT, 1.0),
        (t_grasp, grasp_r, PITCH_DOWN_RIGHT, 1.0),
        (t_grasp + 40, grasp_r, PITCH_DOWN_RIGHT, 0.0),
        (t_lift, start, PITCH_DOWN_RIGHT, 0.0),
        (t_lift + 30, start, PITCH_DOWN_RIGHT, 0.0),
        (t_lift + 140, push, PITCH_DOWN_RIGHT, 0.0),
        (HORIZON, push, PITCH_DOWN_RIGHT, 0.0),
    ]
    left = [
        (0, left0[:3], left0[3:], 0.0),
        (90 + dt(), s + [0.0, 0.0, 0.08], PITCH_DOWN_LEFT, 1.0),
        (t_grasp, grasp_l, PITCH_DOWN_LEFT, 1.0),
        (t_grasp + 40, grasp_l, PITCH_DOWN_LEFT, 0.0),
        (t_lift, HOLD, PITCH_DOWN_LEFT, 0.0),
        (HORIZON, HOLD, PITCH_DOWN_LEFT, 0.0),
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
    os.environ.setdefault("MUJOCO_GL", "egl")
    from dm_control import mujoco
    from dm_control.rl import control
    from gym_aloha.constants import ASSETS_DIR, DT
    from gym_aloha.tasks.sim_end_effector import (
        InsertionEndEffectorTask,
        TransferCubeEndEffectorTask,
    )

    pose = object_pose(task, seed)  # 7 per object, in the scene's joint order
    base = TransferCubeEndEffectorTask if task == "transfer-cube" else InsertionEndEffectorTask

    class Task(base):
        def initialize_episode(self, physics):
            self.initialize_robots(physics)
            physics.data.qpos[16 : 16 + len(pose)] = pose  # after the arms' 16 joints
            super(base, self).initialize_episode(physics)

        def get_observation(self, physics):
            return {"qpos": self.get_qpos(physics)}

    name = "transfer_cube" if task == "transfer-cube" else "insertion"
    physics = mujoco.Physics.from_xml_path(
        str(ASSETS_DIR / f"bimanual_viperx_end_effector_{name}.xml")
    )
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
    pose = object_pose(task, seed)
    if task == "transfer-cube":
        left, right = transfer_cube_waypoints(pose[:3], left0, right0, style_rng)
    else:
        left, right = insertion_waypoints(pose[:3], pose[7:10], left0, right0, style_rng)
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
