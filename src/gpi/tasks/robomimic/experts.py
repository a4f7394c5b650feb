"""Scripted experts for Lift, Can and Square: phase machines on the true object pose.

robomimic's human demonstrations cannot be downloaded here, so demonstrations
are generated: each expert reads the object's pose from the simulator (not
from the policy's observation), and walks the phases approach → align →
descend → grasp → lift → carry → place / insert → release → retreat with P
control in the controller's units (`env.POS_SCALE`, `env.ROT_SCALE`). Each
episode draws its own style (speed, hover height, grasp offset, small action
noise), so the set varies the way several human operators would.

Square (6.8 mm clearance) needs more than P control: while the nut is carried
the arm servoes the *nut's* centre over the peg with an integral term, turns
the nut's yaw onto the peg's, and lowers only when aligned; a nut that stops
above the peg is lifted, re-aligned and lowered again (wiggle and retry).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gpi.frames import yaw_of
from gpi.tasks.robomimic.env import POS_SCALE, ROT_SCALE, check_task

__all__ = ["ExpertStyle", "ScriptedExpert"]

# Fewer steps held still (see `act`): a pose held for many steps leaves states a
# state-based policy cannot tell apart (when to move on?). Can and Square: the grasp
# rises as the fingers close. Can: the descent ends once the arm stops going down
# (blocked short of the can's centre; 13% of Can demos held still there for 10+
# steps). Square keeps its descent (ending it early grasped the handle too high:
# 8 of 12 expert episodes against 10); Lift its holds (its demos and results were
# made that way, and GPI lifts the cube at 100%).
_RISE_WHILE_CLOSING = {"lift": False, "can": True, "square": True}
_DESCEND_UNTIL_BLOCKED = {"lift": False, "can": True, "square": False}
# the gripper pointing straight down: eef x = world x, y = −world y, z = −world z
_DOWN = np.diag([1.0, -1.0, -1.0])


def _rot(q_xyzw: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q_xyzw).as_matrix()


def _rotvec(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(m).as_rotvec()


def _rz(psi: float) -> np.ndarray:
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _wrap(a: float, period: float) -> float:
    """a wrapped into [−period/2, period/2)."""
    return float((a + period / 2) % period - period / 2)


@dataclass(frozen=True)
class ExpertStyle:
    """One episode's way of doing the task (drawn per episode by `draw`)."""

    speed: float = 0.8  # largest position command, in action units
    hover: float = 0.08  # metres above the grasp point before descending
    lift: float = 0.12  # metres lifted after the grasp
    grasp_offset: tuple = (0.0, 0.0, 0.0)  # metres, added to the grasp point
    close_steps: int = 10
    noise: float = 0.05  # std of the action noise on the arm's six commands

    @classmethod
    def draw(cls, rng: np.random.Generator) -> ExpertStyle:
        return cls(
            speed=float(rng.uniform(0.5, 1.0)),
            hover=float(rng.uniform(0.05, 0.12)),
            lift=float(rng.uniform(0.08, 0.16)),
            grasp_offset=tuple(float(v) for v in rng.uniform(-0.004, 0.004, 3)),
            close_steps=int(rng.integers(8, 14)),
            noise=float(rng.uniform(0.0, 0.08)),
        )


class ScriptedExpert:
    """`act(env, obs) → action (7,)` for one episode; `reset()` between episodes."""

    def __init__(self, task: str, style: ExpertStyle | None = None, rng=None):
        check_task(task)
        self.task = task
        self.style = style or ExpertStyle()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.reset()

    def reset(self) -> None:
        self.phase = "approach"
        self.t_phase = 0
        self.integral = np.zeros(2)
        self.retries = 0
        self._low = None

    # -- the task's geometry, read from the simulator -----------------------------------
    def _object(self, env) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation matrix) of the object to grasp."""
        sim = env.sim
        if self.task == "lift":
            bid = env.cube_body_id
        elif self.task == "can":
            bid = env.obj_body_id["Can"]
        else:
            bid = env.obj_body_id["SquareNut"]
        q = sim.data.body_xquat[bid]  # MuJoCo: w, x, y, z
        return np.array(sim.data.body_xpos[bid]), _rot(np.r_[q[1:], q[0]])

    def _grasp_point(self, env) -> tuple[np.ndarray, float, float]:
        """(point, finger-axis heading, symmetry period of that heading)."""
        pos, rot = self._object(env)
        if self.task == "lift":  # fingers across the cube's faces
            return pos, yaw_of(rot), np.pi / 2
        if self.task == "can":  # a cylinder: any heading; keep the arm's
            return pos, None, np.pi
        # square: the handle, a bar along the nut's x; fingers across it (nut's y)
        sid = env.sim.model.site_name2id("SquareNut_handle_site")
        return np.array(env.sim.data.site_xpos[sid]), yaw_of(rot) + np.pi / 2, np.pi

    def _place_point(self, env) -> np.ndarray:
        if self.task == "can":
            # the can's quarter of the goal bin, at its near edge: the quarter's centre
            # (y 0.40) is past the arm's reach at carrying height (≈ 0.375)
            x, _, z = env.target_bin_placements[env.object_to_id["can"]]
            return np.array([x, env.bin2_pos[1] + 0.06, z], float)
        return np.array(env.sim.data.body_xpos[env.peg1_body_id], float)

    # -- control ------------------------------------------------------------------------
    def _move(self, eef: np.ndarray, target: np.ndarray, speed: float | None = None):
        speed = self.style.speed if speed is None else speed
        return np.clip((target - eef) / POS_SCALE, -speed, speed)

    def _turn(self, rot: np.ndarray, heading: float | None, period: float) -> np.ndarray:
        """Rotation command toward pointing down with the finger axis on `heading`."""
        yaw_now = yaw_of(rot @ _DOWN.T)
        if heading is None:
            psi = yaw_now
        else:
            # finger axis = eef y = heading (yaw − π/2): choose the nearest yaw that gives it
            psi = yaw_now + _wrap(heading + np.pi / 2 - yaw_now, period)
        err = _rotvec(_rz(psi) @ _DOWN @ rot.T)
        return np.clip(err / ROT_SCALE * 1.5, -1.0, 1.0)

    def _next(self, phase: str) -> None:
        self.phase, self.t_phase = phase, 0

    def act(self, env, obs: dict) -> np.ndarray:
        s = self.style
        eef = np.asarray(obs["robot0_eef_pos"], float)
        rot = _rot(obs["robot0_eef_quat"])
        point, heading, period = self._grasp_point(env)
        point = point + np.asarray(s.grasp_offset)
        self.t_phase += 1
        grip, turn = -1.0, self._turn(rot, heading, period)
        hover = point + np.array([0.0, 0.0, s.hover])
        if self.phase == "approach":
            move = self._move(eef, hover)
            if np.linalg.norm(hover - eef) < 0.01 and np.abs(turn).max() < 0.1:
                self._next("descend")
        elif self.phase == "descend":
            move = self._move(eef, point, min(s.speed, 0.5))
            blocked = (
                _DESCEND_UNTIL_BLOCKED[self.task]
                and self._low is not None
                and self._low - eef[2] < 5e-4
            )
            self._low = eef[2]
            if (
                np.linalg.norm(point - eef) < 0.006
                or self.t_phase > 40
                or (blocked and self.t_phase > 3)
            ):
                self._next("grasp")
        elif self.phase == "grasp":
            move, grip = self._move(eef, point, 0.3), 1.0
            if _RISE_WHILE_CLOSING[self.task] and self.t_phase > s.close_steps // 2:
                # rise slowly once the fingers touch: a grasp held still for many steps
                # leaves states a state-based policy cannot tell apart (when to lift?)
                move = self._move(eef, np.r_[point[:2], eef[2] + 0.02], 0.1)
            if self.t_phase >= s.close_steps:
                self._next("lift")
                self._lift_from = eef.copy()
        else:
            move, grip, turn = self._carry(env, eef, rot)
        arm = np.concatenate([move, turn])
        arm = arm + s.noise * self.rng.standard_normal(6)
        return np.concatenate([np.clip(arm, -1.0, 1.0), [grip]])

    def _carry(self, env, eef, rot):
        """The phases after the grasp: lift, carry, place / insert, release, retreat."""
        s = self.style
        grip = 1.0
        turn = self._turn(rot, None, np.pi)
        up = self._lift_from + np.array([0.0, 0.0, s.lift])
        if self.task == "lift" or self.phase == "lift":
            move = self._move(eef, np.r_[eef[:2], up[2]])
            if self.task != "lift" and eef[2] > up[2] - 0.01:
                self._next("carry")
            return move, grip, turn
        place = self._place_point(env)
        if self.task == "can":
            above = np.r_[place[:2], max(up[2], place[2] + 0.15)]
            if self.phase == "carry":
                move = self._move(eef, above)
                if np.linalg.norm(above[:2] - eef[:2]) < 0.02:
                    self._next("release")
            else:  # drop into the bin, then leave
                move, grip = self._move(eef, above, 0.3), -1.0
            return move, grip, turn
        return self._insert(env, eef, rot, place, up)

    def _insert(self, env, eef, rot, peg, up):
        """Square: the nut's centre servoed over the peg, its yaw turned onto the peg's."""
        nut, nut_rot = self._object(env)
        peg_rot = env.sim.data.body_xmat[env.peg1_body_id].reshape(3, 3)
        # any quarter turn fits the square peg; not the one with the handle (the nut's x)
        # pointing away from the robot (+x): the arm cannot reach that far at this height
        fits = [yaw_of(peg_rot) + k * np.pi / 2 for k in range(4)]
        fits = [f for f in fits if np.cos(f) < 0.5]
        yaw_err = min((_wrap(f - yaw_of(nut_rot), 2 * np.pi) for f in fits), key=abs)
        turn = self._turn(rot, None, np.pi)
        turn[2] = np.clip(turn[2] + 1.5 * yaw_err / ROT_SCALE, -1.0, 1.0)
        xy_err = peg[:2] - nut[:2]
        self.integral = np.clip(self.integral + xy_err, -0.05, 0.05)
        xy = eef[:2] + xy_err + 0.1 * self.integral
        grip = 1.0
        aligned = np.linalg.norm(xy_err) < 0.004 and abs(yaw_err) < 0.03
        top = peg[2] + 0.13  # nut well above the peg's top (peg 0.1 tall)
        if self.phase == "carry":
            move = self._move(eef, np.r_[xy, max(up[2], eef[2] + top - nut[2])])
            if aligned and nut[2] > peg[2] + 0.08:
                self._next("lower")
                self._low = None
        elif self.phase == "lower":
            move = self._move(eef, np.r_[xy, eef[2] - 0.02], 0.4)
            low = nut[2]
            if low < env.table_offset[2] + 0.04:
                self._next("release")
            elif self._low is not None and self._low - low < 2e-4 and self.t_phase > 10:
                self._next("retry")  # stuck on the peg's top: lift, re-align
                self.retries += 1
            self._low = low if self.t_phase % 5 == 0 or self._low is None else self._low
        elif self.phase == "retry":
            move = self._move(eef, np.r_[xy + self.rng.normal(0, 0.002, 2), eef[2] + 0.03], 0.4)
            if self.t_phase > 6:
                self._next("carry")
        else:  # release, wait for the fingers to open (or they drag the nut up), rise
            grip = -1.0
            rise = 0.0 if self.t_phase < 12 else 0.05
            move = self._move(eef, np.r_[eef[:2], eef[2] + rise], 0.3)
        return move, grip, turn
