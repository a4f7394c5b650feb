"""Robot parts given as joints, in an object's frame through a MuJoCo model's kinematics.

Appendix C.1's relative frame on an arm: the end effector's motion is composed in the
frame of the object the arm approaches and mapped back to joint targets through the
robot's kinematics. Two pieces, both declared by data (`gpi.spec.KinematicsDecl`):

* `MujocoChains`: serial chains in an MJCF model (the robot's own file), each a list
  of joint names read from the policy's raw state and a site (the grasp point): the
  sites' poses (forward kinematics, `mj_kinematics`), whether each chain's fingers
  touch each object (the model's contact pairs after `mj_fwdPosition`, fingers set
  from the gripper coordinate, objects from their poses in the state), and joint
  targets that bring each site to a pose (damped least squares on the site Jacobian,
  `mj_jacSite`, a few Gauss-Newton steps within the joint limits);
* `KinematicFrame`: the composition. At fit (`prepare`), from the demos alone: each
  demo state's site poses G_κ and those of its joint target G*_κ, its objects' poses,
  and per chain whether it holds its object (`gpi.frames.hold_phases`: the gripper
  command below `close_below` with the object within `hold_radius` of the site and in
  contact). At each step, per chain and per composed κ (the runtime's, query or
  follow), with M the rigid map carrying κ's object pose onto the current one (the
  identity while κ holds it, or in the "world" frame):
      v = λ1 · M·(G*_κ ⊖ G_κ)  +  λ2 · (M·G_κ ⊖ G),
  weighted over the K demos (`gpi.flows.compose`); the chain's joint targets bring G
  to G ⊕ v by damped least squares. Other coordinates keep the joint-space command.

ALOHA's arms (`gpi.tasks.aloha.kinematics`) are one such declaration; mujoco is
imported only when a model is built.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.flows import compose
from gpi.frames import hold_phases, quat_wxyz_to_matrix, rotation_exp, rotation_log, se3_map

__all__ = ["Chain", "KinematicFrame", "MujocoChains", "resolve_model_path"]


@dataclass(frozen=True)
class Chain:
    """One serial chain: its MJCF `joints`, read from raw-state coordinates `index`;
    the `site` whose pose is moved; the raw-state coordinate of its `gripper` (0 closed
    … 1 open), the MJCF `fingers` joints set from it (closed + g · (open − closed)) and
    the finger geoms whose contacts count as touching an object."""

    joints: tuple[str, ...]
    index: tuple[int, ...]
    site: str
    gripper: int | None = None
    fingers: tuple[str, ...] = ()
    finger_closed: tuple[float, ...] = ()
    finger_open: tuple[float, ...] = ()
    finger_geoms: tuple[str, ...] = ()


def resolve_model_path(path: str) -> Path:
    """An MJCF path, or "package:relative/path" inside an installed package's files."""
    if ":" in path and not Path(path).exists() and not path[1:3] == ":\\":
        from importlib import resources

        package, rel = path.split(":", 1)
        try:
            root = resources.files(package)
        except ModuleNotFoundError:
            raise ValueError(f"kinematics.mjcf: package {package!r} is not installed "
                             f"({path!r})") from None  # fmt: skip
        out = Path(str(root / rel))
    else:
        out = Path(path)
    if not out.is_file():
        raise ValueError(f"kinematics.mjcf: no model file at {out} ({path!r})")
    return out


class MujocoChains:
    """Forward kinematics, contacts and IK of serial chains in one MJCF model (see the
    module). `objects`: per object, (its body name, the raw-state index of its 7
    coordinates: position, wxyz quaternion). Every chain has the same joint count."""

    def __init__(self, mjcf: str, chains, objects=(), damping: float = 0.01,
                 iterations: int = 3, rotation_length: float = 0.1,
                 max_step: float = 0.2):  # fmt: skip
        import mujoco

        self._mj = mujoco
        self.chains = tuple(chains)
        if not self.chains:
            raise ValueError("kinematics: at least one chain is needed")
        n = {len(c.joints) for c in self.chains}
        if len(n) != 1:
            raise ValueError(f"kinematics.chain: every chain needs the same number of joints, "
                             f"got {[len(c.joints) for c in self.chains]}")  # fmt: skip
        for c in self.chains:
            if len(c.index) != len(c.joints):
                raise ValueError(f"kinematics.chain {c.site!r}: {len(c.joints)} joints, "
                                 f"{len(c.index)} state coordinates")  # fmt: skip
        # m per rad: how rotation errors weigh against position in the IK; rad: the
        # largest joint change of one IK iteration (keeps it on its branch)
        self.damping, self.iterations = float(damping), int(iterations)
        self.rot_length, self.max_step = float(rotation_length), float(max_step)
        self.model = mujoco.MjModel.from_xml_path(str(resolve_model_path(mjcf)))
        self.data = mujoco.MjData(self.model)
        m = self.model

        def ident(kind, name: str, what: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ValueError(f"kinematics: the model has no {what} named {name!r}")
            return int(i)

        J, S, G, B = (mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_SITE,
                      mujoco.mjtObj.mjOBJ_GEOM, mujoco.mjtObj.mjOBJ_BODY)  # fmt: skip
        self.sites = [ident(S, c.site, "site") for c in self.chains]
        jid = [[ident(J, j, "joint") for j in c.joints] for c in self.chains]
        self.qadr = np.array([[m.jnt_qposadr[j] for j in arm] for arm in jid])
        self.dofadr = np.array([[m.jnt_dofadr[j] for j in arm] for arm in jid])
        self.lower = np.array([[m.jnt_range[j, 0] for j in arm] for arm in jid])
        self.upper = np.array([[m.jnt_range[j, 1] for j in arm] for arm in jid])
        self.finger_qadr = [np.array([m.jnt_qposadr[ident(J, f, "joint")] for f in c.fingers],
                                     np.int64) for c in self.chains]  # fmt: skip
        self.finger_geoms = [{ident(G, g, "geom") for g in c.finger_geoms} for c in self.chains]
        self.objects = tuple((str(b), int(i)) for b, i in objects)
        bodies = [ident(B, b, "body") for b, _ in self.objects]
        self.object_geoms = [set(np.flatnonzero(m.geom_bodyid == b).tolist()) for b in bodies]
        self.object_qadr = [int(m.jnt_qposadr[m.body_jntadr[b]]) for b in bodies]
        self._index = np.array([c.index for c in self.chains])
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))

    @property
    def n_chains(self) -> int:
        return len(self.chains)

    # -- forward ------------------------------------------------------------------------
    def _set_chains(self, q: np.ndarray) -> None:
        for c in range(self.n_chains):
            self.data.qpos[self.qadr[c]] = q[list(self.chains[c].index)]

    def site_poses(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Site positions (..., n_chains, 3) and rotations (..., n_chains, 3, 3) of raw
        states (or joint commands) q (..., D)."""
        q = np.asarray(q, np.float64)
        flat = q.reshape(-1, q.shape[-1])
        n = self.n_chains
        pos, rot = np.empty((len(flat), n, 3)), np.empty((len(flat), n, 3, 3))
        d = self.data
        for i, row in enumerate(flat):
            self._set_chains(row)
            self._mj.mj_kinematics(self.model, d)
            for c in range(n):
                s = self.sites[c]
                pos[i, c] = d.site_xpos[s]
                rot[i, c] = d.site_xmat[s].reshape(3, 3)
        return pos.reshape(q.shape[:-1] + (n, 3)), rot.reshape(q.shape[:-1] + (n, 3, 3))

    def object_poses(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The objects' positions (..., n_objects, 3) and rotations (..., n_objects, 3, 3)
        in raw states x."""
        x = np.asarray(x, np.float64)
        o = np.stack([x[..., i : i + 7] for _, i in self.objects], axis=-2)
        return o[..., :3], quat_wxyz_to_matrix(o[..., 3:])

    def contacts(self, x: np.ndarray) -> np.ndarray:
        """(..., n_chains, n_objects) bool: chain c's fingers touch object o at raw
        states x, by the model's contact pairs."""
        x = np.asarray(x, np.float64)
        flat = x.reshape(-1, x.shape[-1])
        n_obj = len(self.objects)
        out = np.zeros((len(flat), self.n_chains, n_obj), dtype=bool)
        d = self.data
        for i, row in enumerate(flat):
            self._set_chains(row)
            for c, chain in enumerate(self.chains):
                if chain.gripper is not None and chain.fingers:
                    g = row[chain.gripper]
                    lo = np.asarray(chain.finger_closed, np.float64)
                    hi = np.asarray(chain.finger_open, np.float64)
                    d.qpos[self.finger_qadr[c]] = g * (hi - lo) + lo
            for (_, at), qadr in zip(self.objects, self.object_qadr):
                d.qpos[qadr : qadr + 7] = row[at : at + 7]
            self._mj.mj_fwdPosition(self.model, d)
            for con in d.contact[: d.ncon]:
                pair = {int(con.geom1), int(con.geom2)}
                for c in range(self.n_chains):
                    if pair & self.finger_geoms[c]:
                        for o in range(n_obj):
                            if pair & self.object_geoms[o]:
                                out[i, c, o] = True
        return out.reshape(x.shape[:-1] + (self.n_chains, n_obj))

    # -- inverse ------------------------------------------------------------------------
    def solve(self, q: np.ndarray, p_goal: np.ndarray, R_goal: np.ndarray) -> np.ndarray:
        """q (D,) with each chain's joints moved so that its site reaches (p_goal[c],
        R_goal[c]): damped least squares on the site Jacobian, `iterations` steps from
        q (a start on the right branch: the joint-space command), each joint's step at
        most `max_step` rad, clipped to the joint limits; other coordinates as in q."""
        mj, m, d = self._mj, self.model, self.data
        out = np.array(q, np.float64, copy=True)
        n, nj = self.n_chains, self._index.shape[1]
        damp = self.damping**2 * np.eye(6)
        J = np.empty((n, 6, nj))
        for _ in range(self.iterations):
            self._set_chains(out)
            mj.mj_kinematics(m, d)
            mj.mj_comPos(m, d)
            p = d.site_xpos[self.sites]
            R = d.site_xmat[self.sites].reshape(n, 3, 3)
            err = np.concatenate(
                [p_goal - p, self.rot_length * rotation_log(R_goal @ np.swapaxes(R, -1, -2))],
                -1,
            )
            for c in range(n):
                mj.mj_jacSite(m, d, self._jacp, self._jacr, self.sites[c])
                J[c, :3] = self._jacp[:, self.dofadr[c]]
                J[c, 3:] = self.rot_length * self._jacr[:, self.dofadr[c]]
            JT = np.swapaxes(J, -1, -2)
            dq = (JT @ np.linalg.solve(J @ JT + damp, err[..., None]))[..., 0]
            dq *= np.minimum(1.0, self.max_step
                             / np.maximum(np.abs(dq).max(-1, keepdims=True), 1e-12))  # fmt: skip
            out[self._index] = np.clip(out[self._index] + dq, self.lower, self.upper)
        return out


class KinematicFrame:
    """The chains' motion composed in their objects' frames (or the world's) and mapped
    to joint targets (see the module). `chain_object`: per chain, the index of the
    object it approaches; `params`: GPI's λ1, λ2 (read, not copied)."""

    def __init__(self, kin: MujocoChains, chain_object, frame: str, params,
                 close_below: float = 0.5, hold_radius: float = 0.05):  # fmt: skip
        if frame not in ("object", "world"):
            raise ValueError(f"frame: expected 'object' or 'world', got {frame!r}")
        self.kin, self.frame, self.params = kin, frame, params
        self.chain_object = tuple(int(o) for o in chain_object)
        self.close_below, self.hold_radius = float(close_below), float(hold_radius)

    def prepare(self, states: np.ndarray, offsets: np.ndarray, cols, starts, ends) -> None:
        """The per-demo-state tables: site poses of the states and of their joint
        targets (the states with `offsets`, the demos' commands less the state, added
        at raw-state coordinates `cols`), the objects' poses, and the hold phases per
        chain."""
        X = np.asarray(states, np.float64)
        targets = X.copy()
        targets[:, cols] = X[:, cols] + np.asarray(offsets, np.float64)
        self.P, self.R = self.kin.site_poses(X)
        Pa, Ra = self.kin.site_poses(targets)
        self.v_prog = Pa - self.P
        self.w_prog = rotation_log(Ra @ np.swapaxes(self.R, -1, -2))
        self.obj_t, self.obj_R = self.kin.object_poses(X)
        n = self.kin.n_chains
        self.hold = np.zeros((len(X), n), dtype=bool)
        for a, b in zip(np.asarray(starts).tolist(), np.asarray(ends).tolist()):
            for arm, chain in enumerate(self.kin.chains):
                if chain.gripper is None:
                    continue
                o = self.chain_object[arm]
                near = np.linalg.norm(self.P[a:b, arm] - self.obj_t[a:b, o],
                                      axis=-1) < self.hold_radius  # fmt: skip

                def contact(t, a=a, arm=arm, o=o, near=near):  # the model's contact pairs
                    return bool(near[t]) and bool(self.kin.contacts(X[a + t])[arm, o])

                closed = targets[a:b, chain.gripper] < self.close_below
                self.hold[a:b, arm] = hold_phases(closed, contact)

    def solve(self, X: np.ndarray, cols, command: np.ndarray, runtime) -> np.ndarray:
        """`command` (B, len(cols): the joint-space command at raw-state coordinates
        `cols`) with each chain's joints replaced by the IK of the composed motion of
        this step's demos (`runtime.step_flat`, `runtime.step_weight`)."""
        X = np.asarray(X, np.float64)
        out = X.copy()
        out[:, cols] = command
        flat_all = np.rint(runtime.step_flat).astype(np.int64)
        o = list(self.chain_object)
        lam1, lam2, lam2_rot = self.params.lambda1, self.params.lambda2, self.params.rotation_gain
        for b in range(len(X)):
            flat, w = flat_all[b], runtime.step_weight[b]
            P, R = self.kin.site_poses(X[b])  # (n, 3), (n, 3, 3)
            obj_t, obj_R = self.kin.object_poses(X[b])
            # (K, n): the map from κ's object pose to the current one, per chain
            A, t = se3_map(self.obj_t[flat][:, o], self.obj_R[flat][:, o], obj_t[o], obj_R[o])
            world = self.hold[flat] | (self.frame == "world")
            A = np.where(world[..., None, None], np.eye(3), A)
            t = np.where(world[..., None], 0.0, t)
            prog_v = np.einsum("kaij,kaj->kai", A, self.v_prog[flat])
            prog_w = np.einsum("kaij,kaj->kai", A, self.w_prog[flat])
            att_v = np.einsum("kaij,kaj->kai", A, self.P[flat]) + t - P
            att_w = rotation_log(A @ self.R[flat] @ np.swapaxes(R, -1, -2))
            v = compose(w, lam1 * prog_v + lam2 * att_v)
            om = compose(w, lam1 * prog_w + lam2_rot * att_w)
            out[b] = self.kin.solve(out[b], P + v, rotation_exp(om) @ R)
        return out[:, cols]
