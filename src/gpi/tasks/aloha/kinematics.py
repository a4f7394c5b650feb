"""ALOHA's arms through the env's own MuJoCo model: grasp-point poses, contacts, IK.

`AlohaKinematics(task)` loads gym-aloha's MJCF of the task (the model the env
steps) and answers, from the policy's state [qpos (14), env_state (7 per
object)] alone:

* `grasp_poses(q)`: each arm's grasp point, the site `cali_<arm>_site1` on
  its gripper link, 15 cm out between the fingertips (where the cube's centre
  sits in a grasp: within 2 mm over the scripted demos), as position and
  rotation (forward kinematics, `mj_kinematics`);
* `contacts(x)`: whether each arm's fingers touch each object (the env's own
  contact pairs after `mj_fwdPosition`, objects placed from env_state);
* `solve(q, p, R)`: joint targets that bring each grasp point to (p, R), by
  damped least squares on the site Jacobian (`mj_jacSite`), a few
  Gauss-Newton steps, within the joints' limits.
"""

from __future__ import annotations

import numpy as np

from gpi.frames import rotation_log
from gpi.tasks.aloha.env import ALOHA_TASKS, check_task

__all__ = ["AlohaKinematics", "ARM_JOINTS", "GRIPPER_INDEX", "ARM_OBJECT"]

ARMS = ("left", "right")
# each arm's 6 joints and its gripper in the 14-d qpos
ARM_JOINTS = ((0, 1, 2, 3, 4, 5), (7, 8, 9, 10, 11, 12))
GRIPPER_INDEX = (6, 13)
# the object (index in env_state) each arm picks: transfer-cube, the cube for both (the
# right lifts it, the left takes it over); insertion, the socket (left) and the peg (right)
ARM_OBJECT = {"transfer-cube": (0, 0), "insertion": (1, 0)}
OBJECT_BODIES = {"transfer-cube": ("box",), "insertion": ("peg", "socket")}
ROT_LENGTH = 0.1  # m per rad: how rotation errors weigh against position in the IK
MAX_STEP = 0.2  # rad: the largest joint change of one IK iteration (keeps it on its branch)


class AlohaKinematics:
    """Forward kinematics, contacts and IK of one ALOHA task's model (see the module)."""

    def __init__(self, task: str, damping: float = 0.01, iterations: int = 3):
        import mujoco
        from gym_aloha.constants import ASSETS_DIR

        check_task(task)
        self.task = task
        self.damping, self.iterations = float(damping), int(iterations)
        self._mj = mujoco
        xml = ASSETS_DIR / f"bimanual_viperx_{ALOHA_TASKS[task]}.xml"
        self.model = mujoco.MjModel.from_xml_path(str(xml))
        self.data = mujoco.MjData(self.model)
        m = self.model
        name = lambda kind, n: mujoco.mj_name2id(m, kind, n)  # noqa: E731
        self.sites = [name(mujoco.mjtObj.mjOBJ_SITE, f"cali_{a}_site1") for a in ARMS]
        joints = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")
        jid = [[name(mujoco.mjtObj.mjOBJ_JOINT, f"vx300s_{a}/{j}") for j in joints] for a in ARMS]
        self.qadr = np.array([[m.jnt_qposadr[j] for j in arm] for arm in jid])
        self.dofadr = np.array([[m.jnt_dofadr[j] for j in arm] for arm in jid])
        self.lower = np.array([[m.jnt_range[j, 0] for j in arm] for arm in jid])
        self.upper = np.array([[m.jnt_range[j, 1] for j in arm] for arm in jid])
        fingers = ("left_finger", "right_finger")
        self.finger_qadr = np.array(
            [[m.jnt_qposadr[name(mujoco.mjtObj.mjOBJ_JOINT, f"vx300s_{a}/{f}")] for f in fingers]
             for a in ARMS])  # fmt: skip
        self.finger_geoms = [
            {name(mujoco.mjtObj.mjOBJ_GEOM, f"vx300s_{a}/10_{f}_gripper_finger")
             for f in ("left", "right")} for a in ARMS]  # fmt: skip
        bodies = [name(mujoco.mjtObj.mjOBJ_BODY, b) for b in OBJECT_BODIES[task]]
        self.object_geoms = [set(np.flatnonzero(m.geom_bodyid == b).tolist()) for b in bodies]
        self.object_qadr = 16  # the objects' free joints follow the arms' 16
        self._arm_index = np.array(ARM_JOINTS)
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    # -- forward ------------------------------------------------------------------------
    def _set_arms(self, q: np.ndarray) -> None:
        for arm in range(2):
            self.data.qpos[self.qadr[arm]] = q[list(ARM_JOINTS[arm])]

    def _site_pose(self, arm: int) -> tuple[np.ndarray, np.ndarray]:
        s = self.sites[arm]
        return self.data.site_xpos[s].copy(), self.data.site_xmat[s].reshape(3, 3).copy()

    def grasp_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grasp-point positions (..., 2, 3) and rotations (..., 2, 3, 3) of joints
        q (..., ≥14) (left arm, right arm)."""
        q = np.asarray(q, np.float64)
        flat = q.reshape(-1, q.shape[-1])
        pos, rot = np.empty((len(flat), 2, 3)), np.empty((len(flat), 2, 3, 3))
        for i, row in enumerate(flat):
            self._set_arms(row)
            self._mj.mj_kinematics(self.model, self.data)
            for arm in range(2):
                pos[i, arm], rot[i, arm] = self._site_pose(arm)
        return pos.reshape(q.shape[:-1] + (2, 3)), rot.reshape(q.shape[:-1] + (2, 3, 3))

    def contacts(self, x: np.ndarray) -> np.ndarray:
        """(..., 2, n_objects) bool: arm a's fingers touch object o, at states x
        (..., 14 + 7 n_objects), by the env's contact pairs."""
        from gym_aloha.constants import unnormalize_puppet_gripper_position

        x = np.asarray(x, np.float64)
        flat = x.reshape(-1, x.shape[-1])
        n_obj = len(self.object_geoms)
        out = np.zeros((len(flat), 2, n_obj), dtype=bool)
        d = self.data
        for i, row in enumerate(flat):
            self._set_arms(row)
            for arm in range(2):
                g = unnormalize_puppet_gripper_position(row[GRIPPER_INDEX[arm]])
                d.qpos[self.finger_qadr[arm]] = (g, -g)
            d.qpos[self.object_qadr : self.object_qadr + 7 * n_obj] = row[14 : 14 + 7 * n_obj]
            self._mj.mj_fwdPosition(self.model, d)
            for c in d.contact[: d.ncon]:
                pair = {int(c.geom1), int(c.geom2)}
                for arm in range(2):
                    if pair & self.finger_geoms[arm]:
                        for o in range(n_obj):
                            if pair & self.object_geoms[o]:
                                out[i, arm, o] = True
        return out.reshape(x.shape[:-1] + (2, n_obj))

    # -- inverse ------------------------------------------------------------------------
    def solve(self, q: np.ndarray, p_goal: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
        """Joint targets (14,): q with each arm's 6 joints moved so that its grasp point
        reaches (p_goal[arm], R_goal[arm]) — damped least squares on the site Jacobian,
        `iterations` steps from q (a start on the right branch: the policy passes its
        joint-space command), each joint's step at most `MAX_STEP` rad, clipped to
        the joint limits; grippers as in q."""
        mj, m, d = self._mj, self.model, self.data
        out = np.array(q[:14], np.float64, copy=True)
        damp = self.damping**2 * np.eye(6)
        J = np.empty((2, 6, 6))
        for _ in range(self.iterations):
            self._set_arms(out)
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            p = d.site_xpos[self.sites]
            R = d.site_xmat[self.sites].reshape(2, 3, 3)
            err = np.concatenate(
                [p_goal - p, ROT_LENGTH * rotation_log(R_goal @ np.swapaxes(R, -1, -2))], -1
            )
            for arm in range(2):
                mj.mj_jacSite(m, d, self._jacp, self._jacr, self.sites[arm])
                J[arm, :3] = self._jacp[:, self.dofadr[arm]]
                J[arm, 3:] = ROT_LENGTH * self._jacr[:, self.dofadr[arm]]
            JT = np.swapaxes(J, -1, -2)
            dq = (JT @ np.linalg.solve(J @ JT + damp, err[..., None]))[..., 0]
            dq *= np.minimum(1.0, MAX_STEP / np.maximum(np.abs(dq).max(-1, keepdims=True), 1e-12))
            arms = self._arm_index
            out[arms] = np.clip(out[arms] + dq, self.lower, self.upper)
        return out
