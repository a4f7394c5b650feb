"""ALOHA's object poses from the top camera, with no learned model (issue 27 §3).

Colour segmentation of the stored 240×320 top frames: the cube and the peg are
red, the socket blue (its red pin sits inside it: red pixels within the socket's
footprint are not the peg). The camera is gym-aloha's `top` (mode "targetbody":
its orientation is not in the MJCF, so it is read as `cam_xpos` / `cam_xmat`
after `mj_forward`), intrinsics from its `fovy` and the frame size. A mask's
weighted centroid is cast as a ray onto the plane at the object's resting height
(its centre's: the visible top and sides centre about there). Yaw: the mask's principal
axis (the peg and the socket, modulo π) or its fourth-order moment (the cube,
modulo π/2); roll and pitch zero while it rests.

While an arm holds an object, the pose follows that gripper rigidly from the last
estimate (forward kinematics of the observed joints: `AlohaKinematics`): an arm
takes hold when its gripper closes (opening below `GRIP_CLOSED`) with its grasp
point within `HOLD_RADIUS` of the estimate — the last arm to close holds it, so a
handover passes it on — and lets go when its gripper opens by `RELEASE` past its
tightest. While held and seen over `SEEN_HELD` of its coverage at rest, its x, y
come from the frame at the height the gripper gives, if that moves it less than
`GATE` (more: the fingers hide part of it). A hidden object (under `MIN_PIXELS`
of coverage) keeps its last pose, and so does a resting one seen under `VISIBLE`
of its coverage at rest (a gripper above it hides part: the centroid of the rest
is off its centre; with `GATE`, this took the lifted peg's error on insertion's
heldout frames from 21.8 to 6.7 mm median, `gpi bench aloha-segment`, since the
hold starts from the last whole view).
"""

from __future__ import annotations

import numpy as np

from gpi.frames import matrix_to_quat_wxyz, rotation_exp
from gpi.tasks.aloha.env import check_task
from gpi.tasks.aloha.kinematics import GRIPPER_INDEX, AlohaKinematics

__all__ = ["AlohaSegmentEncoder", "colour_weights", "OBJECTS"]

# per task, each object in env_state order: (name, colour, half height (m), symmetry)
OBJECTS = {
    "transfer-cube": (("cube", "red", 0.02, 4),),
    "insertion": (("peg", "red", 0.01, 2), ("socket", "blue", 0.02, 2)),
}
RESTING_Z = {"cube": 0.02, "peg": 0.01, "socket": 0.022}  # the centre's height at rest (m)
MIN_PIXELS = 6.0  # coverage below this: the object is hidden
HOLD_RADIUS = 0.03  # m between a grasp point and the object's centre to count as held
GRIP_CLOSED = 0.7  # a gripper's normalised opening below this is closed on something
SEEN_HELD = 0.6  # a held object seen over this fraction of its coverage at rest: measured
VISIBLE = 0.85  # a resting object seen under this fraction of its coverage: partly hidden
RELEASE = 0.05  # a holding gripper this much more open than its tightest: it lets go
GATE = 0.005  # m: a held object's frame estimate further than this from the hold's: unused


def colour_weights(frame: np.ndarray, colour: str) -> tuple[np.ndarray, np.ndarray]:
    """(flat pixel indices, coverage in (0, 1]) of the saturated `colour` ("red" /
    "blue") in an RGB frame (H, W, 3) uint8: the chroma (that channel above the
    other two), so edge pixels mixed with the grey table count in proportion; only
    the pixels it covers (a few hundred), so the moments are cheap."""
    f = np.asarray(frame)
    c = {"red": 0, "blue": 2}[colour]
    # int16, so the difference cannot wrap: the channel above both others by over 40
    chroma = f[..., c].astype(np.int16) - np.maximum(f[..., (c + 1) % 3], f[..., (c + 2) % 3])
    idx = np.flatnonzero(chroma > 40)
    chroma = chroma.ravel()[idx].astype(np.float64)
    return idx, np.clip((chroma - 40.0) / 120.0, 0.0, 1.0)


class AlohaSegmentEncoder:
    """[qpos (14), top frame] → the state policy's [qpos, env_state (7 per object)].

    `__call__(qpos, frame)` for one env at a time (`env_id` picks its history);
    `reset(env_ids)` forgets the history of those envs (all: None)."""

    def __init__(self, task: str, size: tuple[int, int] = (240, 320), n_envs: int = 1):
        import mujoco

        check_task(task)
        self.task, self.size = task, tuple(size)
        self.kin = AlohaKinematics(task)
        m, d = self.kin.model, mujoco.MjData(self.kin.model)
        mujoco.mj_forward(m, d)
        cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "top")
        self.cam_pos = d.cam_xpos[cam].copy()
        self.cam_R = d.cam_xmat[cam].reshape(3, 3).copy()  # columns: camera x, y, z in world
        H, W = self.size
        self.focal = (H / 2.0) / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2.0)
        self.objects = OBJECTS[task]
        rows, cols = np.mgrid[0:H, 0:W]
        # pixel centres' normalised image coordinates (x right, y up, as MuJoCo's camera)
        self._x = (cols + 0.5 - W / 2.0) / self.focal
        self._y = (H / 2.0 - (rows + 0.5)) / self.focal
        self.n_envs = n_envs
        self.reset()

    def reset(self, env_ids=None) -> None:
        ids = range(self.n_envs) if env_ids is None else env_ids
        if not hasattr(self, "_last"):
            self._last = [None] * self.n_envs
            self._grip = [None] * self.n_envs
            self._q_prev = [None] * self.n_envs
            self._coverage = [None] * self.n_envs
        for i in ids:
            self._q_prev[i] = None
            self._coverage[i] = [0.0] * len(self.objects)  # the most seen at rest
            self._last[i] = None  # per object: (position, rotation)
            self._grip[i] = None  # per object: (arm, pose of the object in its gripper)

    # -- one frame ------------------------------------------------------------------
    def _ray_to_plane(self, x: float, y: float, z_plane: float) -> np.ndarray:
        ray = self.cam_R @ np.array([x, y, -1.0])
        s = (z_plane - self.cam_pos[2]) / ray[2]
        return self.cam_pos + s * ray

    def measure(self, frame: np.ndarray) -> list[tuple[np.ndarray, float, float] | None]:
        """Per object: (centre position at rest, yaw, coverage, the centroid's normalised
        image coordinates) from the frame alone, or None."""
        out = []
        W = self.size[1]
        found = {c: colour_weights(frame, c) for c in {o[1] for o in self.objects}}
        socket = None
        for name, colour, _half, sym in reversed(self.objects):  # the socket before the peg
            idx, w = found[colour]
            if name == "peg" and socket is not None:  # the socket's red pin is not the peg
                r, c = idx // W, idx % W
                keep = ~((r >= socket[0]) & (r <= socket[1]) & (c >= socket[2]) & (c <= socket[3]))
                idx, w = idx[keep], w[keep]
            total = float(w.sum())
            if total < MIN_PIXELS:
                out.append(None)
                continue
            px, py = self._x.ravel()[idx], self._y.ravel()[idx]
            x, y = float(w @ px / total), float(w @ py / total)
            dx, dy = px - x, py - y
            if sym == 4:  # a square: the fourth-order moment's angle, modulo π/2
                # (an axis-aligned square's moment is negative real: arg π is yaw 0)
                yaw = float(np.angle(-(w @ (dx + 1j * dy) ** 4)) / 4.0)
            else:  # the principal axis, modulo π
                cxx, cyy, cxy = w @ (dx * dx), w @ (dy * dy), w @ (dx * dy)
                yaw = float(0.5 * np.arctan2(2 * cxy, cxx - cyy))
            # the visible surface (top and the sides facing the camera) centres near the
            # object's own height: the ray meets that plane
            out.append((self._ray_to_plane(x, y, RESTING_Z[name]), yaw, total, (x, y)))
            if name == "socket":  # its footprint, a pixel wider each side
                r, c = (idx[w > 0.2] // W), (idx[w > 0.2] % W)
                socket = (r.min() - 1, r.max() + 1, c.min() - 1, c.max() + 1)
        return out[::-1]

    def __call__(self, qpos: np.ndarray, frame: np.ndarray, env_id: int = 0) -> np.ndarray:
        qpos = np.asarray(qpos, np.float64)
        seen = self.measure(frame)
        last = self._last[env_id] or [None] * len(self.objects)
        grip = self._grip[env_id] or [None] * len(self.objects)
        q = [qpos[g] for g in GRIPPER_INDEX]
        if min(q) < GRIP_CLOSED or any(g is not None for g in grip):
            P, R = self.kin.site_poses(qpos)  # only a closed gripper can hold or take hold
        q_prev, self._q_prev[env_id] = self._q_prev[env_id], q
        poses = []
        for o, m in enumerate(seen):
            holder = grip[o]
            if holder is not None and q[holder[0]] > holder[3] + RELEASE:  # it opens
                holder = None
            if last[o] is not None:
                # the last arm to close on the object holds it (a handover passes it on):
                # closed now, and open at the last step or holding nothing then
                for arm in range(2):
                    closes = q[arm] < GRIP_CLOSED and (
                        q_prev is None or q_prev[arm] >= GRIP_CLOSED or holder is None
                    )
                    if not closes or (holder is not None and holder[0] == arm):
                        continue
                    if np.linalg.norm(P[arm] - last[o][0]) < HOLD_RADIUS:
                        p, Ro = last[o]
                        holder = (arm, R[arm].T @ (p - P[arm]), R[arm].T @ Ro, q[arm])
            if holder is not None:
                arm, off_p, off_R, q_min = holder
                pose = (P[arm] + R[arm] @ off_p, R[arm] @ off_R)
                if m is not None and m[2] >= SEEN_HELD * self._coverage[env_id][o]:
                    # seen well enough in the gripper: its x, y from the frame, at the
                    # height the gripper gives, and the grasp offset follows — unless
                    # that moves it over GATE: then fingers hide part of it (a peg's
                    # visible end is off its centre) and the hold stands
                    p = self._ray_to_plane(*m[3], pose[0][2])
                    if np.linalg.norm(p - pose[0]) < GATE:
                        pose = (p, pose[1])
                        off_p = R[arm].T @ (p - P[arm])
                holder = (arm, off_p, off_R, min(q_min, q[arm]))
            elif m is None or (last[o] is not None and m[2] < VISIBLE * self._coverage[env_id][o]):
                # hidden, or partly hidden (a gripper above it): the centroid of what is
                # left is off the object's centre, so the last whole view stands
                pose = last[o] if last[o] is not None else (np.zeros(3), np.eye(3))
            else:
                p, yaw, cover, _ = m
                pose = (p, rotation_exp(np.array([0.0, 0.0, yaw])))
                self._coverage[env_id][o] = max(self._coverage[env_id][o], cover)
            grip[o] = holder
            poses.append(pose)
        self._last[env_id], self._grip[env_id] = poses, grip
        env_state = np.concatenate([np.r_[p, matrix_to_quat_wxyz(Rm)] for p, Rm in poses])
        return np.r_[qpos, env_state]
