"""The one object-frame mechanism (`gpi.frames`, issue 27 §1): round trips, the
approach/hold switch, and equivariance of the policies that use it."""

from __future__ import annotations

import numpy as np
import pytest

from gpi.frames import (
    frame_name,
    from_frame,
    hold_phases,
    quat_wxyz_to_matrix,
    rotation_exp,
    rotation_log,
    se2_from_frame,
    se2_to_frame,
    se3_map,
    to_frame,
)

rng = np.random.default_rng(0)


def _rotations(n):
    q = rng.normal(size=(n, 4))
    return quat_wxyz_to_matrix(q)


def test_frame_names_one_vocabulary_and_the_older_pusht_names():
    assert frame_name("relative", ("object", "world")) == "object"
    assert frame_name("absolute", ("object", "world")) == "world"
    assert frame_name("joints", ("object", "world", "joints")) == "joints"
    with pytest.raises(ValueError, match="frame: expected one of"):
        frame_name("joints", ("object", "world"))


def test_se2_round_trip_and_batch_bits():
    o, th, p = rng.normal(size=(7, 2)) * 100, rng.uniform(-4, 4, 7), rng.normal(size=(7, 2)) * 100
    np.testing.assert_allclose(se2_from_frame(o, th, se2_to_frame(o, th, p)), p, atol=1e-9)
    rows = np.stack([se2_to_frame(o[i], th[i], p[i]) for i in range(7)])
    assert np.array_equal(rows, se2_to_frame(o, th, p))  # one row or a batch: the same bits


def test_se3_round_trip_rotation_log_exp_and_maps():
    R, o, p = _rotations(9), rng.normal(size=(9, 3)), rng.normal(size=(9, 3))
    np.testing.assert_allclose(from_frame(o, R, to_frame(o, R, p)), p, atol=1e-12)
    np.testing.assert_allclose(from_frame(o, None, to_frame(o, None, p)), p, atol=1e-12)
    w = rng.normal(size=(9, 3))
    w *= (rng.uniform(0, np.pi - 1e-3, 9) / np.linalg.norm(w, axis=1))[:, None]
    np.testing.assert_allclose(rotation_log(rotation_exp(w)), w, atol=1e-9)
    near_pi = np.array([[0.0, 0.0, np.pi]])  # the axis from the symmetric part
    np.testing.assert_allclose(rotation_exp(rotation_log(rotation_exp(near_pi))),
                               rotation_exp(near_pi), atol=1e-9)  # fmt: skip
    # the map carrying frame 1 onto frame 2 takes a point's frame-1 coordinates along
    R2, o2 = _rotations(9), rng.normal(size=(9, 3))
    A, b = se3_map(o, R, o2, R2)
    mapped = np.einsum("kij,kj->ki", A, p) + b
    np.testing.assert_allclose(to_frame(o2, R2, mapped), to_frame(o, R, p), atol=1e-12)
    np.testing.assert_allclose(A @ R, R2, atol=1e-12)


def test_hold_starts_at_a_closed_gripper_in_contact_and_ends_when_it_opens():
    closed = np.array([1, 1, 0, 0, 1, 1, 1, 0, 0, 1, 1], bool)  # closed at the start: no grasp
    contact = np.array([0, 0, 0, 1, 0, 1, 0, 0, 0, 1, 1], bool)
    hold = hold_phases(closed, contact)
    assert hold.tolist() == [0, 0, 0, 0, 0, 1, 1, 0, 0, 1, 1]
    asked = []
    lazy = hold_phases(closed, lambda t: asked.append(t) or bool(contact[t]))
    assert lazy.tolist() == hold.tolist()
    assert asked == [0, 1, 4, 5, 9]  # only closed steps while not holding
    with pytest.raises(ValueError, match="closed"):
        hold_phases(closed, contact[:-1])


# -- PushT: the block frame is an SE(2) object frame -----------------------------------
def _se2(state, phi, pivot, shift):
    """The PushT state moved by a rigid transform: rotate by phi about pivot, then shift."""
    from gpi.frames import rotate

    out = np.array(state, np.float64)
    for sl in (slice(0, 2), slice(2, 4)):
        out[sl] = rotate(phi, out[sl] - pivot) + pivot + shift
    out[4] = (out[4] + phi) % (2 * np.pi)
    return out


def test_pusht_object_frame_is_equivariant_with_the_demos_moved_with_the_object():
    """Move the block and the agent by one rigid transform, the demos with them (the
    block's metric terms then rank them as before): the commanded displacement rotates
    with the block, to 1e-9, away from the workspace bounds."""
    from gpi.data.pusht import load_pusht_lowdim
    from gpi.frames import rotate
    from gpi.tasks.pusht import PUSHT_PRESETS
    from gpi.tasks.pusht.config import build_pusht_policy
    from gpi.tasks.pusht.controller import PushTController

    states, actions = load_pusht_lowdim(None)
    states, actions = states[:40], actions[:40]
    phi, pivot, shift = 0.7, np.array([256.0, 256.0]), np.array([12.0, -9.0])
    moved_states = [np.stack([_se2(x, phi, pivot, shift) for x in s]) for s in states]
    moved_actions = [rotate(phi, a - pivot) + pivot + shift for a in actions]
    cfg = PUSHT_PRESETS["tuned"].replace(noise_start=0.0, suppress_steps=0, smoothing=1.0,
                                         horizon=1)  # fmt: skip
    assert cfg.frame == "object"
    pol = PushTController(build_pusht_policy(cfg, states, actions), cfg)
    moved_pol = PushTController(build_pusht_policy(cfg, moved_states, moved_actions), cfg)
    for x in (states[3][20], states[11][5], states[25][40], np.array([300.0, 200, 250, 260, 1])):
        moved = _se2(x, phi, pivot, shift)
        pol.reset(seed=0)
        moved_pol.reset(seed=0)
        target, moved_target = pol.act(x), moved_pol.act(moved)
        assert np.all((target > 1) & (target < 511) & (moved_target > 1) & (moved_target < 511))
        np.testing.assert_allclose(moved_target - moved[:2], rotate(phi, target - x[:2]),
                                   atol=1e-9)  # fmt: skip
    # the demos left where they are, the block's terms all but off (weight 1e-12; 0 is
    # refused): the object frame still rotates the action with the block, the world's not
    light = cfg.replace(w_block=1e-12, w_angle=1e-12)
    for frame, rotates in (("object", True), ("world", False)):
        c = light.replace(frame=frame)
        p = PushTController(build_pusht_policy(c, states, actions), c)
        x = np.array([300.0, 200, 250, 260, 1.0])
        moved = _se2(x, phi, pivot, shift)
        du = p.act(moved) - moved[:2] - rotate(phi, p.act(x) - x[:2])
        assert (np.abs(du).max() < 1e-9) == rotates, (frame, du)


def test_matrix_to_quaternion_round_trips_including_half_turns():
    from gpi.frames import matrix_to_quat_wxyz

    for R in list(_rotations(6)) + [rotation_exp(np.array([0.0, np.pi, 0.0]))]:
        np.testing.assert_allclose(quat_wxyz_to_matrix(matrix_to_quat_wxyz(R)), R, atol=1e-9)


def test_colour_masks_take_no_bright_grey_pixel():
    """uint8: 250 + 40 wraps to 34, which once let every bright grey pixel (the arms)
    into the red mask; now only saturated pixels are listed."""
    from gpi.tasks.aloha.segment import colour_weights

    frame = np.array([[[250, 250, 250], [230, 20, 20], [76, 76, 76], [255, 230, 230]]], np.uint8)
    idx, w = colour_weights(frame, "red")
    assert idx.tolist() == [1] and w[0] > 0.9
