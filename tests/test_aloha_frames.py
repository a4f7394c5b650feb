"""ALOHA in the object frame (issue 27 §2): the arms' kinematics on the env's own model,
the approach/hold switch read from the demos, and a grasp that follows the cube.

Runs in the ALOHA environment (`make aloha-check`)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gym_aloha")
pytest.importorskip("dm_control")

from gpi.tasks.aloha.env import make_aloha_env, object_pose  # noqa: E402
from gpi.tasks.aloha.generate import generate_aloha_demos  # noqa: E402
from gpi.tasks.aloha.kinematics import AlohaKinematics  # noqa: E402
from gpi.tasks.aloha.policy import ALOHA_PRESETS, AlohaGPI  # noqa: E402
from gpi.tasks.aloha.runner import load_aloha_demos  # noqa: E402

GEN = 12_000_000  # the reserved generation seeds (protocols.md)
N_DEMOS = 50


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("aloha_frames") / "tc"
    generate_aloha_demos("transfer-cube", out, (GEN, GEN + 2 * N_DEMOS), n_keep=N_DEMOS,
                         cameras=(), progress=False)  # fmt: skip
    return load_aloha_demos("transfer-cube", out)[0]


def _closing_step(commands: np.ndarray) -> int:
    """The first step the right gripper's command falls below half after it opened."""
    opened = np.flatnonzero(commands >= 0.5)[0]
    return int(opened + np.flatnonzero(commands[opened:] < 0.5)[0])


def test_grasp_point_contacts_and_the_hold_switch_read_from_a_demo(demos):
    kin = AlohaKinematics("transfer-cube")
    x, a = demos.observations[0], demos.actions[0]
    P, _ = kin.site_poses(x[:, :14])
    t = _closing_step(a[:, 13])
    # the site between the fingertips is where the cube sits once grasped
    assert np.linalg.norm(P[t + 30, 1] - x[t + 30, 14:17]) < 0.015
    assert kin.contacts(x[t + 30])[1, 0] and not kin.contacts(x[0])[1, 0]
    pol = AlohaGPI("transfer-cube").fit(demos)
    hold = pol.adapter_.hold[: len(x)]
    right, left = hold[:, 1], hold[:, 0]
    assert not right[:t].any() and right[t : t + 40].sum() >= 30  # closed at the start: no grasp
    # the right opens at the handover (± a step: the policy's command is q + (a − q))
    release = t + np.flatnonzero(a[t:, 13] >= 0.5)[0] + 1
    assert not right[release:].any() and left[release:].all()


def test_ik_brings_the_grasp_point_to_the_demos_target_pose(demos):
    kin = AlohaKinematics("transfer-cube")
    x, a = demos.observations[1], demos.actions[1]
    for t in (20, 100, 200, 300):
        goal_p, goal_R = kin.site_poses(a[t])
        joints = kin.solve(x[t, :14], goal_p, goal_R)
        p, R = kin.site_poses(joints)
        assert np.abs(p - goal_p).max() < 5e-4
        assert np.abs(R - goal_R).max() < 5e-3
        assert np.all(joints[:6] >= kin.lower[0]) and np.all(joints[:6] <= kin.upper[0])


def _grasp_offsets(pol, env, seeds, site):
    """Per seed, the cube's centre in the right gripper's frame (m) at its closing step."""
    out = []
    for s in seeds:
        obs = env.reset(s)
        pol.reset(seed=s)
        opened = False
        for _ in range(250):
            a = pol.act(np.r_[obs["qpos"], obs["env_state"]])
            opened |= a[13] >= 0.5
            if opened and a[13] < 0.5:
                d = env.physics.data
                R = d.site_xmat[site].reshape(3, 3)
                out.append((obs["env_state"][:3] - d.site_xpos[site]) @ R)
                break
            obs, _ = env.step(a)
    return np.array(out)


def test_the_object_frame_grasps_a_displaced_cube_where_the_demos_grasp_it(demos):
    """Cubes placed (gym-aloha's sampler, tune seeds) ≥ 2 cm from every demo's cube: at
    the step the right gripper's command closes below half, the cube sits in the
    gripper where the demos' own grasps hold it (their mean offset; the demos grasp
    8 mm from the grasp point, median, so that is the reference, not the point itself):
    within 6 mm (median over the placements) in the object frame, several times
    closer than following the demo's joints."""
    kin = AlohaKinematics("transfer-cube")
    cubes = np.array([o[0, 14:17] for o in demos.observations])
    ref = []
    for x, a in zip(demos.observations, demos.actions):
        t = _closing_step(a[:, 13])
        kin.contacts(x[t])  # places the whole model at that state
        R = kin.data.site_xmat[kin.sites[1]].reshape(3, 3)
        ref.append((x[t, 14:17] - kin.data.site_xpos[kin.sites[1]]) @ R)
    ref = np.mean(ref, axis=0)
    seeds = [
        s
        for s in range(300000, 300060)
        if np.linalg.norm(cubes - object_pose("transfer-cube", s)[:3], axis=1).min() >= 0.02
    ]
    assert len(seeds) >= 5
    env = make_aloha_env("transfer-cube")
    site = env.physics.model.name2id("cali_right_site1", "site")
    errors = {}
    for frame in ("object", "joints"):
        pol = AlohaGPI("transfer-cube", ALOHA_PRESETS["transfer-cube"].replace(frame=frame))
        off = _grasp_offsets(pol.fit(demos), env, seeds, site)
        assert len(off) == len(seeds)
        errors[frame] = float(np.median(np.linalg.norm(off - ref, axis=1)))
    assert errors["object"] < 0.006, errors
    assert errors["object"] * 3 < errors["joints"], errors
