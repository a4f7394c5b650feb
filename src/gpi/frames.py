"""Object frames: a demonstration adapted to where the object is (appendix C.1), once.

A *frame* is an object's pose read from the state: SE(2) (position, angle) on
the plane, SE(3) (position, rotation) for arms, or its position alone (a
translation frame). A demo's robot part (the agent, an end effector) is
expressed in the frame of the object it is approaching, and in the world
frame once the object is held; the policy composes progression and attraction
there and maps the result back with the current object's pose. Moving the
object and the robot by one rigid transform then moves the action by it.

The approach / hold switch is read from each demo (`hold_phases`): an arm
approaches its object from the start until its gripper closes in contact with
it, holds it until the gripper opens, then approaches again. A task without a
gripper (PushT's pusher) approaches for the whole demo.

One vocabulary of frame names across tasks (`FRAMES`, the `--frame` option):
"world" (absolute coordinates), "object" (relative to the approached object),
and task-specific values of the same option ("joints": ALOHA's joint-space
policy). The older PushT names "absolute" / "relative" are read as "world" /
"object" (`frame_name`).

Everything here is numpy on arrays (..., d): one row or a batch, the same bits.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "FRAMES",
    "FRAME_ALIASES",
    "frame_name",
    "rotate",
    "se2_to_frame",
    "se2_from_frame",
    "quat_wxyz_to_matrix",
    "matrix_to_quat_wxyz",
    "yaw_of",
    "rotation_log",
    "rotation_exp",
    "quat_conjugate",
    "quat_log_axis_angle",
    "quat_multiply",
    "to_frame",
    "from_frame",
    "se3_map",
    "hold_phases",
    "pose2d_from_keypoints",
]

FRAMES = ("world", "object", "joints", "relative-action")
FRAME_ALIASES = {"absolute": "world", "relative": "object"}


def frame_name(name: str, allowed: tuple[str, ...], what: str = "frame") -> str:
    """The canonical frame name of `name` (aliases accepted), checked against the
    values a task offers; a clear error otherwise."""
    canonical = FRAME_ALIASES.get(name, name)
    if canonical not in allowed:
        raise ValueError(f"{what}: expected one of {allowed}, got {name!r}")
    return canonical


# -- SE(2): PushT's block frame -------------------------------------------------------
def rotate(theta: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R(θ)·v for v (..., 2), written out elementwise (the same bits for any batch shape)."""
    theta = np.asarray(theta, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    c, s = np.cos(theta), np.sin(theta)
    x, y = v[..., 0], v[..., 1]
    out = np.empty(np.broadcast(x, c).shape + (2,))  # (np.broadcast_shapes costs 4 µs)
    out[..., 0] = c * x - s * y
    out[..., 1] = s * x + c * y
    return out


def se2_to_frame(origin: np.ndarray, theta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """A world point p (..., 2) in the frame at `origin` (..., 2) rotated by θ:
    R(−θ)(p − origin)."""
    return rotate(-np.asarray(theta, np.float64), np.asarray(p, np.float64) - origin)


def se2_from_frame(origin: np.ndarray, theta: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The inverse of `se2_to_frame`: R(θ)p + origin."""
    return rotate(theta, p) + np.asarray(origin, np.float64)


def pose2d_from_keypoints(
    keypoints: np.ndarray, reference: np.ndarray, max_rms: float | None = None
) -> np.ndarray:
    """(B, 3) x, y, θ (θ in [0, 2π)) of a rigid body from its keypoints (B, 2P) (or (2P,)
    → (3,)): the rotation and translation that carry `reference` (P, 2), the keypoints
    in the body's own frame, onto them, least squares (2-D Kabsch). `max_rms`: rows whose
    fit leaves a larger RMS residual are refused (they are not this body's keypoints);
    None: 5% of the reference's RMS radius."""
    K = np.asarray(keypoints, np.float64)
    one = K.ndim == 1
    L = np.asarray(reference, np.float64).reshape(-1, 2)
    if K.shape[-1] != 2 * L.shape[0]:
        raise ValueError(f"keypoints: expected {2 * L.shape[0]} numbers per row, got {K.shape[-1]}")
    W = K.reshape(-1, L.shape[0], 2)
    lm, wm = L.mean(0), W.mean(1)
    Lc, Wc = L - lm, W - wm[:, None]
    if max_rms is None:
        max_rms = 0.05 * float(np.sqrt(np.mean(np.sum(Lc**2, axis=1))))
    cross = np.sum(Lc[None, :, 0] * Wc[..., 1] - Lc[None, :, 1] * Wc[..., 0], axis=1)
    dot = np.sum(Lc[None, :, 0] * Wc[..., 0] + Lc[None, :, 1] * Wc[..., 1], axis=1)
    theta = np.mod(np.arctan2(cross, dot), 2.0 * np.pi)
    c, s = np.cos(theta), np.sin(theta)
    pos = wm - np.stack([c * lm[0] - s * lm[1], s * lm[0] + c * lm[1]], axis=1)
    fitted = np.stack([c[:, None] * L[None, :, 0] - s[:, None] * L[None, :, 1],
                       s[:, None] * L[None, :, 0] + c[:, None] * L[None, :, 1]], -1)  # fmt: skip
    rms = np.sqrt(np.mean(np.sum((fitted + pos[:, None] - W) ** 2, axis=-1), axis=1))
    bad = ~(rms <= max_rms)  # NaN too
    if bad.any():
        b = int(np.argmax(bad))
        raise ValueError(f"keypoints: row {b} is not the body's {L.shape[0]} keypoints (rigid "
                         f"fit RMS {rms[b]:.3g}, at most {max_rms:.3g})")  # fmt: skip
    out = np.concatenate([pos, theta[:, None]], axis=1)
    return out[0] if one else out


# -- SE(3): arms ------------------------------------------------------------------------
def quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of wxyz quaternions (..., 4) (normalised first)."""
    q = np.asarray(q, np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def matrix_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """A unit wxyz quaternion (w ≥ 0) of one rotation matrix (3, 3)."""
    w = np.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
    if w > 1e-6:
        q = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w),
                      (R[1, 0] - R[0, 1]) / (4 * w)])  # fmt: skip
    else:  # a half turn: the axis from the diagonal
        q = np.r_[0.0, np.sqrt(np.clip((np.diag(R) + 1.0) / 2.0, 0.0, 1.0))]
    return q / np.linalg.norm(q)


def yaw_of(R: np.ndarray) -> float:
    """The yaw of a rotation matrix about world z (its x axis's heading)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def rotation_log(R: np.ndarray) -> np.ndarray:
    """The axis-angle vectors (..., 3) of rotation matrices (..., 3, 3), angle in [0, π]."""
    R = np.asarray(R, np.float64)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    axis = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                     R[..., 1, 0] - R[..., 0, 1]], -1)  # fmt: skip
    s = np.sin(angle)
    small = s < 1e-6
    # near 0: log R ≈ the skew part; near π: the axis from the symmetric part
    scale = np.where(small, 0.5, angle / (2.0 * np.where(small, 1.0, s)))[..., None]
    out = scale * axis
    near_pi = small & (cos < 0)
    if np.any(near_pi):
        B = (R[near_pi] + np.eye(3)) / 2.0
        col = np.argmax(np.diagonal(B, axis1=-2, axis2=-1), axis=-1)
        v = B[np.arange(len(col)), :, col]
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
        out[near_pi] = v * np.pi
    return out


def rotation_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3) (Rodrigues)."""
    w = np.asarray(w, np.float64)
    angle = np.linalg.norm(w, axis=-1)[..., None, None]
    K = np.zeros(w.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    small = angle < 1e-9
    a = np.where(small, 1.0, angle)
    s = np.where(small, 1.0, np.sin(a) / a)
    c = np.where(small, 0.5, (1.0 - np.cos(a)) / (a * a))
    return np.eye(3) + s * K + c * (K @ K)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton product a ⊗ b of xyzw quaternions (..., 4) (robosuite's order)."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw,
                     aw * bw - ax * bx - ay * by - az * bz], axis=-1)  # fmt: skip


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """The conjugate of xyzw quaternions (..., 4): the inverse of a unit one."""
    return np.asarray(q, np.float64) * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_log_axis_angle(q_to: np.ndarray, q_from: np.ndarray) -> np.ndarray:
    """The world-frame axis-angle (..., 3) of the rotation from q_from to q_to
    (xyzw): log(q_to ⊗ q_from⁻¹), the shorter way round."""
    r = quat_multiply(q_to, quat_conjugate(q_from))
    v, w = r[..., :3], r[..., 3]
    sign = np.where(w < 0, -1.0, 1.0)[..., None]  # q ≡ −q: the rotation below π
    v, w = sign * v, np.abs(w)
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w[..., None])
    return np.divide(angle * v, s, out=np.zeros_like(v), where=s > 1e-12)


def to_frame(origin: np.ndarray, R: np.ndarray | None, p: np.ndarray) -> np.ndarray:
    """A world point p (..., 3) in the frame at `origin` with rotation R (..., 3, 3):
    Rᵀ(p − origin); R None: a translation frame, p − origin."""
    d = np.asarray(p, np.float64) - origin
    return d if R is None else np.einsum("...ji,...j->...i", np.asarray(R, np.float64), d)


def from_frame(origin: np.ndarray, R: np.ndarray | None, p: np.ndarray) -> np.ndarray:
    """The inverse of `to_frame`: R p + origin."""
    p = np.asarray(p, np.float64)
    return (
        p if R is None else np.einsum("...ij,...j->...i", np.asarray(R, np.float64), p)
    ) + origin


def se3_map(src_t, src_R, dst_t, dst_R):
    """The rigid map that carries the frame (src_t, src_R) onto (dst_t, dst_R):
    returns (A, b) with p ↦ A p + b and R ↦ A R, A = dst_R src_Rᵀ. Rotations None:
    a translation frame (A = I)."""
    src_t, dst_t = np.asarray(src_t, np.float64), np.asarray(dst_t, np.float64)
    if src_R is None:
        eye = np.broadcast_to(np.eye(3), src_t.shape[:-1] + (3, 3))
        return eye, dst_t - src_t
    A = np.asarray(dst_R, np.float64) @ np.swapaxes(np.asarray(src_R, np.float64), -1, -2)
    return A, dst_t - np.einsum("...ij,...j->...i", A, src_t)


# -- the approach / hold switch -------------------------------------------------------
def hold_phases(closed: np.ndarray, contact) -> np.ndarray:
    """Per step of one demo, whether the arm holds its object: from the first step its
    gripper is closed while in contact with the object, until the first step it is
    open again; approaching otherwise (a gripper closed away from the object, as at a
    demo's start, is not a grasp). `closed`: (T,) bool; `contact`: (T,) bool, or a
    function of the step (asked only at closed steps while not holding: a contact
    test may be costly)."""
    closed = np.asarray(closed, bool)
    if closed.ndim != 1:
        raise ValueError(f"closed: expected (T,), got {closed.shape}")
    if not callable(contact):
        table = np.asarray(contact, bool)
        if table.shape != closed.shape:
            raise ValueError(f"closed {closed.shape}, contact {table.shape}: expected two (T,)")
        contact = table.__getitem__
    hold = np.zeros_like(closed)
    holding = False
    for t in range(closed.size):
        if holding and not closed[t]:
            holding = False
        elif not holding and closed[t] and contact(t):
            holding = True
        hold[t] = holding
    return hold
