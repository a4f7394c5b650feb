"""ALOHA's object poses from the top camera without a learned model (issue 27 §3).

Runs in the ALOHA environment (`make aloha-check`)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gym_aloha")
pytest.importorskip("dm_control")

from gpi.cli import main  # noqa: E402
from gpi.frames import quat_wxyz_to_matrix, yaw_of  # noqa: E402
from gpi.tasks.aloha.env import make_aloha_env  # noqa: E402
from gpi.tasks.aloha.segment import AlohaSegmentEncoder, colour_weights  # noqa: E402

TABLE = np.array([76, 76, 76], np.uint8)


def _settled(task: str, seed: int, steps: int = 30):
    env = make_aloha_env(task, cameras=("top",), size=(240, 320))
    obs = env.reset(seed)
    for _ in range(steps):  # the objects drop onto the table
        obs, _ = env.step(obs["qpos"])
    return env, obs


@pytest.mark.parametrize("task", ["transfer-cube", "insertion"])
def test_resting_objects_are_found_to_millimetres_from_the_frame_alone(task):
    enc = AlohaSegmentEncoder(task)
    errors, yaws = [], []
    for seed in (300001, 300002, 300003):
        _, obs = _settled(task, seed)
        for o, m in enumerate(enc.measure(obs["images"]["top"])):
            true = obs["env_state"][7 * o : 7 * o + 7]
            errors.append(np.linalg.norm(m[0] - true[:3]))
            yaws.append(abs(m[1] - yaw_of(quat_wxyz_to_matrix(true[3:]))))
    assert np.median(errors) < 0.003 and max(errors) < 0.006, errors
    assert np.rad2deg(max(yaws)) < 5.0, yaws


def test_the_sockets_red_pin_is_not_taken_for_the_peg():
    """Paint the peg out and a red patch inside the socket's footprint: no peg is seen."""
    enc = AlohaSegmentEncoder("insertion")
    _, obs = _settled("insertion", 300001)
    frame = obs["images"]["top"].copy()
    idx, _ = colour_weights(frame, "red")
    frame.reshape(-1, 3)[idx] = TABLE
    blue, w = colour_weights(frame, "blue")
    rows, cols = blue[w > 0.5] // 320, blue[w > 0.5] % 320
    r, c = int(np.median(rows)), int(np.median(cols))
    frame[r - 1 : r + 2, c - 4 : c + 5] = (220, 20, 20)
    peg, socket = enc.measure(frame)
    assert peg is None and socket is not None
    frame[5:10, 5:30] = (220, 20, 20)  # a red patch elsewhere is taken for it
    assert enc.measure(frame)[0] is not None


def test_a_partly_hidden_resting_object_keeps_its_last_whole_view():
    """A gripper above the peg hides part of it: the centroid of what is left is off
    its centre, so the estimate stays where the whole peg was seen (before: it moved
    with the visible part, and the hold started from there)."""
    enc = AlohaSegmentEncoder("insertion")
    _, obs = _settled("insertion", 300001)
    frame = obs["images"]["top"].copy()
    whole = enc(obs["qpos"], frame)[14:17]
    assert np.linalg.norm(whole - obs["env_state"][:3]) < 0.005
    idx, w = colour_weights(frame, "red")
    cols = idx % 320
    hidden = idx[cols < np.median(cols)]  # the peg's left half, as fingers would hide it
    frame.reshape(-1, 3)[hidden] = TABLE
    peg = enc.measure(frame)[0]
    assert peg is not None and np.linalg.norm(peg[0] - whole) > 0.005  # the half is off
    np.testing.assert_allclose(enc(obs["qpos"], frame)[14:17], whole)


def _lifted_errors(task: str, steps: int, above: float) -> list[float]:
    """The encoder's position error (m) for the first object while it is over `above`
    m high, along the scripted expert's episode of seed 300005 (joints and frames only)."""
    from gpi.tasks.aloha.experts import scripted_joint_actions

    actions, _ = scripted_joint_actions(task, 300005)
    env = make_aloha_env(task, cameras=("top",), size=(240, 320))
    enc = AlohaSegmentEncoder(task)
    obs = env.reset(300005)
    lifted = []
    for t in range(steps):
        est = enc(obs["qpos"], obs["images"]["top"])
        if obs["env_state"][2] > above:
            lifted.append(np.linalg.norm(est[14:17] - obs["env_state"][:3]))
        obs, _ = env.step(actions[t])
    assert len(lifted) > 20
    return lifted


def test_a_lifted_cube_follows_the_gripper_that_holds_it():
    """The state policy lifts the cube; the encoder, given only joints and frames,
    keeps it within 1.5 cm while it is in the air (the frame alone cannot say its
    height)."""
    lifted = _lifted_errors("transfer-cube", 260, 0.06)
    assert np.median(lifted) < 0.015 and max(lifted) < 0.03, (np.median(lifted), max(lifted))


def test_a_lifted_peg_follows_its_gripper_where_fingers_hide_it():
    """The peg in the gripper is half hidden by the fingers: the visible part's centre
    is 1–2 cm off (the frame was used while held, and the error in the air was 2 cm);
    the hold from the last whole view keeps it within a centimetre."""
    lifted = _lifted_errors("insertion", 300, 0.04)
    assert np.median(lifted) < 0.01, np.median(lifted)


def test_the_pixel_encoder_kinds_and_their_inputs_are_checked(tmp_path, capsys):
    out = str(tmp_path / "r.json")
    base = ["eval", "aloha", "--task", "transfer-cube", "--obs", "pixels", "--out", out]
    assert main(base + ["--seeds", "300000:300001"]) == 2  # segment needs --demos
    assert "--demos" in capsys.readouterr().err
    assert main(base + ["--encoder", "segment", "--demos", "d", "--checkpoint", "c"]) == 2
    assert "--checkpoint: only with --encoder action" in capsys.readouterr().err
    assert main(["eval", "aloha", "--task", "transfer-cube", "--demos", "d", "--encoder",
                 "segment", "--out", out]) == 2  # fmt: skip
    assert "only with --obs pixels" in capsys.readouterr().err
