import numpy as np
import pytest

from gpi.data.pusht import load_pusht_lowdim
from gpi.tasks.pusht import (
    PushTAdapter,
    PushTConfig,
    build_pusht_policy,
    dp_initial_state,
    make_env,
    pusht_metric,
    rotate,
)


@pytest.fixture(scope="module")
def demos():
    states, actions = load_pusht_lowdim()
    return states[:30], actions[:30]


def random_states(rng, n):
    return np.c_[rng.uniform(0, 512, (n, 4)), rng.uniform(0, 2 * np.pi, n)]


@pytest.mark.parametrize("frame", ["relative", "absolute"])
def test_frame_conversion_round_trips(rng, frame):
    ad = PushTAdapter(frame)
    s = random_states(rng, 50)
    targets = rng.uniform(0, 512, (50, 2))
    f = ad.features(s)
    assert np.allclose(ad.position_to_world(s, f[:, :2]), s[:, :2])  # R(θ)p̃ + p_b = p_a
    u = ad.velocity_from_env(s, targets)
    assert np.allclose(ad.env_action(s, u), np.clip(targets, 0, 512))
    assert np.allclose(f[:, 2:], s[:, 2:])  # the block pose stays in world coordinates


def test_relative_features_are_in_the_block_frame():
    ad = PushTAdapter("relative")
    s = np.array([[300.0, 200.0, 200.0, 200.0, np.pi / 2]])  # agent 100 px along world +x
    assert np.allclose(ad.features(s)[0, :2], [0.0, -100.0])  # = −y in a frame turned by 90°
    assert np.allclose(ad.velocity_to_world(s, [[0.0, -1.0]]), [[1.0, 0.0]])  # displacements rotate


def rigid(states, targets, phi, shift):
    """Rotate the whole scene by phi about the origin and translate it."""
    s = states.copy()
    s[:, 0:2] = rotate(phi, states[:, 0:2]) + shift
    s[:, 2:4] = rotate(phi, states[:, 2:4]) + shift
    s[:, 4] = np.mod(states[:, 4] + phi, 2 * np.pi)
    return s, rotate(phi, targets) + shift


def test_a_rigid_motion_of_the_scene_rotates_the_action_and_does_not_translate_it(demos):
    states, targets = demos
    cfg = PushTConfig().replace(frame="relative")
    phi, shift = 0.7, np.array([40.0, -25.0])
    moved = [rigid(s, a, phi, shift) for s, a in zip(states, targets)]
    p0 = build_pusht_policy(cfg, states, targets)
    p1 = build_pusht_policy(cfg, [m[0] for m in moved], [m[1] for m in moved])
    ad = PushTAdapter("relative")
    rng = np.random.default_rng(1)
    for i in rng.integers(0, len(states), 8):
        x = states[i][rng.integers(0, len(states[i]))] + np.r_[rng.normal(0, 5, 2), 0, 0, 0]
        xm, _ = rigid(x[None], np.zeros((1, 2)), phi, shift)
        d0 = ad.velocity_to_world(x, p0.act(ad.features(x)))
        d1 = ad.velocity_to_world(xm[0], p1.act(ad.features(xm[0])))
        assert np.allclose(d1, rotate(phi, d0), atol=1e-6)  # rotates, no translation
        t0 = ad.env_action(x, p0.act(ad.features(x)))
        t1 = ad.env_action(xm[0], p1.act(ad.features(xm[0])))
        if np.all((t0 > 0) & (t0 < 512)) and np.all((t1 > 0) & (t1 < 512)):
            assert np.allclose(t1, rotate(phi, t0) + shift, atol=1e-6)


def test_metric_is_the_papers_weighted_sum_with_full_so2_angle():
    m = pusht_metric(1.0, 2.0, 3.0)
    a = np.array([0.0, 0.0, 0.0, 0.0, 0.1])
    b = np.array([3.0, 4.0, 6.0, 8.0, 2 * np.pi - 0.1])  # 0.2 rad apart across the wrap
    assert m.distance(a, b) == pytest.approx(5 / 512 + 2 * 10 / 512 + 3 * 0.2 / np.pi)
    c = a.copy()
    c[4] = 0.1 + np.pi  # a half turn is the largest angle distance, not zero (no symmetry)
    assert m.env_distance(a, c) == pytest.approx(3.0)
    assert [t.role for t in m.terms] == ["robot", "env", "env"]


def test_demo_velocities_are_commanded_offsets(demos):
    states, targets = demos
    ad = PushTAdapter("absolute")
    _, vels = ad.demos(states[:1], targets[:1])
    assert np.allclose(vels[0], targets[0] - states[0][:, :2])


def test_dp_initial_state_rule_and_the_real_env():
    # computed once from Diffusion Policy's published rule (protocols.md); the
    # angle is randn·2π − π, not wrapped (seed 100049 draws −13.4)
    want = {
        0: [222, 97, 217, 292, 3.0079994677219553],
        100000: [235, 124, 335, 128, -0.9049274284249247],
        100049: [143, 388, 104, 324, -13.41298796393892],
    }
    for seed, state in want.items():
        assert np.allclose(dp_initial_state(seed), state, rtol=0, atol=1e-12)
    env = make_env()
    assert env.spec.id == "gym_pusht/PushT-v0" and env.spec.max_episode_steps == 300
    s = dp_initial_state(100000)
    obs, _ = env.reset(seed=100000, options={"reset_to_state": s})
    assert np.allclose(obs[:2], s[:2])  # the agent is placed exactly
    env.close()


def test_the_tuned_preset_is_the_sweeps_choice():
    import json
    from pathlib import Path

    from gpi.tasks.pusht import PUSHT_PRESETS

    record = Path(__file__).resolve().parents[1] / "docs" / "sweeps" / "pusht_tune.json"
    chosen = json.loads(record.read_text())["chosen"]
    assert PUSHT_PRESETS["tuned"] == PushTConfig.from_dict(chosen)
    assert json.loads(record.read_text())["seeds"] == [300000, 300100]  # tune seeds only
