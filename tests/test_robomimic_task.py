"""robomimic on robosuite 1.5: the seed rule, the scripted experts, generated files and
their replay, GPI's arm action (progression + attraction in the controller's units),
and the runner through the harness."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import FakeClock

pytest.importorskip("robosuite")
pytest.importorskip("h5py")

from gpi.data.robomimic import read_robomimic  # noqa: E402
from gpi.tasks.robomimic.env import (  # noqa: E402
    OBS_KEYS,
    POS_SCALE,
    ROT_SCALE,
    env_args,
    low_dim_obs,
    make_robomimic_env,
    reset_to_seed,
)
from gpi.tasks.robomimic.policy import (  # noqa: E402
    ARM_PRESETS,
    ArmConfig,
    ArmGPI,
    ArmKNN,
    arm_metric,
    fill_relative_quat,
    quat_log_axis_angle,
)

GEN = 11_000_000  # the reserved generation seeds (protocols.md)


@pytest.fixture(scope="module")
def lift_file(tmp_path_factory):
    from gpi.tasks.robomimic.generate import generate_robomimic_demos

    path = tmp_path_factory.mktemp("rm") / "lift.hdf5"
    info = generate_robomimic_demos("lift", path, (GEN, GEN + 6), n_keep=4, progress=False)
    return path, info


def _placement(env):
    return np.array(env.sim.data.body_xpos[env.cube_body_id]).copy()


def test_seed_rule_same_seed_same_placement():
    a, b = make_robomimic_env("lift"), make_robomimic_env("lift")
    reset_to_seed(a, 123)
    reset_to_seed(b, 999)  # b's generator moved elsewhere first
    reset_to_seed(b, 123)
    pa, pb = _placement(a), _placement(b)
    np.testing.assert_array_equal(pa, pb)
    np.testing.assert_array_equal(a.sim.get_state().flatten(), b.sim.get_state().flatten())
    reset_to_seed(b, 124)
    assert not np.allclose(_placement(b), pa)  # another seed, another placement


def test_env_args_name_robosuite_15_and_its_controller():
    args = env_args("square")
    assert args["env_name"] == "NutAssemblySquare"
    assert args["env_version"].startswith("1.5")
    arm = args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
    assert arm["type"] == "OSC_POSE" and arm["input_type"] == "delta"
    assert arm["output_max"][:3] == [POS_SCALE] * 3
    json.dumps(args)  # stored as JSON


@pytest.mark.parametrize("task", ["lift", "can", "square"])
def test_scripted_expert_succeeds(task):
    from gpi.tasks.robomimic.experts import ExpertStyle, ScriptedExpert
    from gpi.tasks.robomimic.generate import record_episode

    env = make_robomimic_env(task)
    rng = np.random.default_rng(GEN)
    _, ok = record_episode(env, ScriptedExpert(task, ExpertStyle.draw(rng), rng), GEN)
    assert ok


def test_generated_file_layout_and_reader(lift_file):
    path, info = lift_file
    d = read_robomimic(path, obs_keys=OBS_KEYS)
    assert d.n_episodes == info["episodes_kept"] == 4
    assert info["seeds"][0] == GEN and info["expert_success"] > 0
    assert d.info["env_args"]["env_name"] == "Lift"
    assert d.observations[0].shape[1] == 19  # 3 + 4 + 2 + object 10
    assert sorted(d.info["masks"]) == ["train", "valid"]
    assert all(m.startswith("<mujoco") for m in d.info["model_files"])
    for r in d.extras["rewards"]:  # each demo succeeds, and is still done at its end
        assert r[-1] == 1.0 and r.max() == 1.0


def test_replay_from_stored_states_reproduces_the_observations(lift_file):
    from gpi.tasks.robomimic.generate import replay_robomimic

    r = replay_robomimic(lift_file[0])
    assert r["replay_success"] == r["demos"] == 4
    # the stated tolerance (README): the first step's controller differs (robosuite's
    # reset leaves its dynamics one state stale), a fraction of a millimetre after that
    assert r["max_eef_dev_m"] < 0.005 and r["max_object_dev_m"] < 0.005


def test_generation_refuses_evaluation_seeds(tmp_path):
    from gpi.tasks.robomimic.generate import generate_robomimic_demos

    with pytest.raises(ValueError, match="reserved"):
        generate_robomimic_demos("lift", tmp_path / "x.hdf5", (200000, 200010), progress=False)


def test_quaternion_log_matches_scipy():
    from scipy.spatial.transform import Rotation

    a, b = Rotation.random(50, random_state=1), Rotation.random(50, random_state=2)
    got = quat_log_axis_angle(b.as_quat(), a.as_quat())
    want = (b * a.inv()).as_rotvec()
    np.testing.assert_allclose(got, want, atol=1e-9)
    q = b.as_quat()
    np.testing.assert_allclose(quat_log_axis_angle(-q, q), 0.0, atol=1e-9)  # q ≡ −q


def _fitted(lift_file, **over):
    d = read_robomimic(lift_file[0], obs_keys=OBS_KEYS)
    return ArmGPI("lift", ArmConfig().replace(**over)).fit(d), d


def test_on_a_demo_state_the_action_is_the_demos_command(lift_file):
    pol, d = _fitted(lift_file, k=1)
    x, u = d.observations[1][10], np.clip(d.actions[1][10], -1, 1)
    e = pol.explain(x)
    # demo states are stored as float32: the quaternion geodesic of a rounding is ~3e-5
    assert e["demo"][0] == 1 and e["distance"][0] == pytest.approx(0.0, abs=1e-4)
    np.testing.assert_allclose(e["action"], u, atol=1e-4)  # attraction vanishes on Γ


def test_attraction_pulls_the_eef_back_to_the_curve(lift_file):
    """Off the demo, the position and rotation commands point back to κ's pose (the
    paper's attraction −∇d), in the controller's units, with λ1 = 0 to isolate it."""
    from scipy.spatial.transform import Rotation

    pol, d = _fitted(lift_file, k=1, lambda1=0.0, lambda2=0.5)
    x = d.observations[0][5].copy()
    x[:3] += [0.01, -0.02, 0.005]  # 2.3 cm off
    tilt = Rotation.from_rotvec([0.0, 0.0, 0.2])
    x[3:7] = (tilt * Rotation.from_quat(x[3:7])).as_quat()
    e = pol.explain(x)
    point = e["point"][0]
    np.testing.assert_allclose(e["action"][:3], 0.5 * (point[:3] - x[:3]) / POS_SCALE, atol=1e-9)
    # the rotation command undoes the tilt: about −z, half of it (λ2), in 0.5 rad units
    want = 0.5 * quat_log_axis_angle(point[3:7], x[3:7]) / 0.5
    np.testing.assert_allclose(e["action"][3:6], want, atol=1e-9)
    assert e["action"][5] < 0
    assert e["action"][6] == 0.0  # no attraction on the gripper, and λ1 = 0


def test_binary_gripper_is_the_sign_of_the_blended_command(lift_file):
    """Every demo gripper command is ±1; "binary" takes the sign of the weighted
    mean, "blend" keeps the mean (a fraction half-closes the fingers)."""
    blend, d = _fitted(lift_file, k=5, beta=0.01)
    binary, _ = _fitted(lift_file, k=5, beta=0.01, gripper="binary")
    X = np.concatenate([o[::7] for o in d.observations[:6]])
    g_blend, g_binary = blend.act(X)[:, 6], binary.act(X)[:, 6]
    assert np.any(np.abs(g_blend) < 0.99)  # some states sit between open and closed demos
    np.testing.assert_array_equal(g_binary, np.where(g_blend > 0, 1.0, -1.0))
    with pytest.raises(ValueError, match="gripper"):
        ArmConfig().replace(gripper="half")


def test_metric_terms_and_roles():
    m = arm_metric("square", ArmConfig())
    assert m.dim == 23
    roles = {t.name: t.role for t in m.terms}
    assert roles["eef_pos"] == roles["eef_quat"] == roles["gripper"] == "robot"
    assert roles["nut_pos"] == roles["nut_quat"] == "env"
    kinds = {t.name: t.metric.kind for t in m.terms}
    assert kinds["eef_quat"] == kinds["nut_quat"] == "quaternion"


@pytest.mark.parametrize("task", ["can", "square"])
def test_relative_quat_off_makes_the_metric_blind_to_robosuites_sign_flips(task):
    """robosuite reports the object-to-eef quaternion as q or −q (the same rotation);
    compared as a plain vector that is a jump of 2·|q|·weight, about 11 demo steps
    on Can. Left out, two states that differ only by that sign are at distance 0."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=23)
    for a in (3, 12, 19):  # eef quaternion, relative quaternion, object quaternion
        x[a : a + 4] /= np.linalg.norm(x[a : a + 4])
    flipped = x.copy()
    flipped[12:16] *= -1.0  # object-state[3:7]: the object-to-eef quaternion
    chord = arm_metric(task, ArmConfig().replace(relative_quat="chord"))
    off = arm_metric(task, ArmConfig().replace(relative_quat="off"))
    geodesic = arm_metric(task, ArmConfig().replace(relative_quat="geodesic"))
    assert float(chord.distance(x, flipped)) == pytest.approx(2 * 0.1, rel=1e-9)
    assert float(off.distance(x, flipped)) == 0.0
    assert float(geodesic.distance(x, flipped)) == pytest.approx(0.0, abs=1e-6)
    assert "_to_eef_quat" not in " ".join(t.name for t in off.terms)
    with pytest.raises(ValueError, match="relative_quat: expected one of"):
        ArmConfig().replace(relative_quat="angle")


@pytest.mark.parametrize("task", ["can", "square"])
def test_relative_quat_geodesic_measures_the_rotation_blind_to_the_sign(task):
    """The geodesic term is the relative rotation's angle × weight (as the chord is
    for small angles), and q and −q are the same rotation."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=23)
    for a in (3, 12, 19):
        x[a : a + 4] /= np.linalg.norm(x[a : a + 4])
    cfg = ArmConfig().replace(relative_quat="geodesic")
    w = cfg.object_weight * cfg.object_rot_weight
    m = arm_metric(task, cfg)
    turned = x.copy()
    half = 0.1 / 2  # a 0.1 rad turn about x, composed on the left
    q = x[12:16]
    turned[12:16] = np.cos(half) * q + np.sin(half) * np.array([q[3], -q[2], q[1], -q[0]])
    assert float(m.distance(x, turned)) == pytest.approx(0.1 * w, rel=1e-6)
    flipped = turned.copy()
    flipped[12:16] *= -1.0
    assert float(m.distance(x, flipped)) == pytest.approx(0.1 * w, rel=1e-6)


def test_first_observations_zero_relative_quat_is_filled_with_the_rotation_it_stands_for():
    """robosuite reports the object-to-eef quaternion as zeros on reset; from the next
    step on it is q_eef⁻¹ ⊗ q_object (up to sign), which fills the zeros."""
    env = make_robomimic_env("square")
    x0 = low_dim_obs(reset_to_seed(env, 7))
    assert np.all(x0[12:16] == 0.0)
    filled = fill_relative_quat("square", x0)
    assert np.linalg.norm(filled[12:16]) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_array_equal(np.delete(filled, range(12, 16)), np.delete(x0, range(12, 16)))
    x1 = low_dim_obs(env.step(np.zeros(7))[0])  # still: the same rotation, now reported
    assert abs(float(filled[12:16] @ x1[12:16])) > 0.999
    np.testing.assert_array_equal(fill_relative_quat("square", x1), x1)  # left as is
    batch = fill_relative_quat("square", np.stack([x0, x1]))
    np.testing.assert_array_equal(batch, np.stack([filled, x1]))


def test_knn_ablation_fits_the_same_demos(lift_file):
    d = read_robomimic(lift_file[0], obs_keys=OBS_KEYS)
    knn = ArmKNN("lift", ArmConfig().replace(k=1)).fit(d)
    x = d.observations[2][7]
    np.testing.assert_allclose(knn.act(x), np.clip(d.actions[2][7], -1, 1))


def test_runner_through_the_harness(lift_file):
    from gpi.eval.harness import evaluate

    spec = {"task": "lift", "policy": "gpi", "demos": str(lift_file[0])}
    r = evaluate("robomimic", spec, (300000, 300002), max_steps=60, progress=False)
    assert r["task"] == "robomimic" and r["n_episodes"] == 2
    assert r["policy"]["n_demos"] == 4 and r["policy"]["demo_seeds"][0] == GEN
    assert {"success", "first_success_step", "steps"} <= set(r["per_episode"][0])
    with pytest.raises(ValueError, match="overlap"):
        evaluate("robomimic", spec, (GEN, GEN + 2), max_steps=5, progress=False)


def test_a_watched_rerun_is_the_evaluation_episode(lift_file):
    """The failure analysis reruns episodes through the one episode loop (the
    evaluation's seed rule and policy streams): the same outcome and steps as the
    harness's, and the watcher sees every step. Before, it had its own loop, and
    seeded the policy with the env seed instead of the episode's stream."""
    from gpi.eval.episodes import rerun_watched
    from gpi.eval.harness import evaluate
    from gpi.tasks.robomimic.runner import RobomimicEpisodeRunner

    spec = {"task": "lift", "policy": "gpi", "demos": str(lift_file[0]),
            "config": {"noise_start": 0.02, "noise_end": 0.005}}  # a stochastic policy
    r = evaluate("robomimic", spec, (300000, 300002), policy_seeds=2, max_steps=40,
                 progress=False, workers=1)  # fmt: skip
    seen, actions = [], []
    episodes = [(e["seed"], e["policy_seed"]) for e in r["per_episode"]]

    def watch(env, a, t):
        seen.append(t)
        actions.append(np.shape(a))

    again = rerun_watched(RobomimicEpisodeRunner(spec), episodes, 40, watch,
                          lambda env: len(seen))  # fmt: skip
    # the watcher gets the env's action (7,); before, a single env's action (the
    # controller answers one observation with one action) reached it as a scalar, and
    # the Square analysis failed on it
    assert set(actions) == {(7,)}
    keys = ("success", "steps", "max_reward")
    assert [{k: e.get(k) for k in keys} for e in again] == [
        {k: e.get(k) for k in keys} for e in r["per_episode"]
    ]
    assert [e["_watch"] for e in again] == list(np.cumsum([e["steps"] for e in again]))


def test_a_recording_draws_the_demos_eef_paths_and_sums_to_the_action(lift_file, tmp_path):
    pytest.importorskip("rerun")
    from gpi.eval.harness import record_episodes
    from gpi.eval.viz import read_recording

    spec = {"task": "lift", "policy": "gpi", "demos": str(lift_file[0]), "render": False}
    (path,) = record_episodes("robomimic", spec, [(300000, 0)], tmp_path, max_steps=8)
    rec = read_recording(path)
    assert rec["steps"]["/gpi/weight"] == list(range(8))
    assert {"/camera", "/state/demo_0", "/state/kappa_0"} <= set(rec["entities"])
    s = rec["scalars"]
    # the runtime's action is the weighted sum of the two flows it logged
    np.testing.assert_allclose(s["/gpi/progression"] + s["/gpi/attraction"], s["/gpi/action"],
                               atol=1e-9)  # fmt: skip


def test_expert_through_the_harness():
    from gpi.eval.harness import evaluate

    r = evaluate("robomimic", {"task": "lift", "policy": "expert"}, (300000, 300002),
                 max_steps=200, progress=False)  # fmt: skip
    assert r["pc_success"] == 100.0


def test_demos_of_another_task_are_refused(lift_file):
    from gpi.tasks.robomimic.runner import load_arm_demos

    with pytest.raises(ValueError, match="Lift"):
        load_arm_demos("can", lift_file[0])


def test_low_dim_obs_is_the_policys_state():
    env = make_robomimic_env("can")
    obs = reset_to_seed(env, 5)
    x = low_dim_obs(obs)
    assert x.shape == (23,)
    np.testing.assert_array_equal(x[:3], obs["robot0_eef_pos"])
    np.testing.assert_array_equal(x[9:], obs["object-state"])


def test_object_frame_pull_re_anchors_the_demo_pose_at_this_object(lift_file):
    """Frame "object": before κ's grasp the pull moves the eef to κ's pose relative to
    κ's cube, placed at this cube, not to κ's world position."""
    pol, d = _fitted(lift_file, k=1, lambda1=0.0, lambda2=1.0, attraction_frame="object")
    x = d.observations[0][3].copy()  # gripper open (the approach)
    x[9:12] += [0.02, -0.01, 0.0]  # the cube 2.2 cm away from where κ's was
    e = pol.explain(x)
    assert e["demo"][0] == 0
    np.testing.assert_allclose(e["action"][:3], np.array([0.02, -0.01, 0.0]) / POS_SCALE,
                               atol=1e-4)  # fmt: skip
    with pytest.raises(ValueError, match="attraction_frame"):
        ArmConfig().replace(attraction_frame="tool")


def _turned_about_the_object(x: np.ndarray, yaw: float) -> np.ndarray:
    """Lift state x with the cube turned by `yaw` about world z at its centre and the
    eef carried with it (position about the cube's centre, orientation turned)."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("z", yaw)
    y = x.astype(np.float64).copy()
    o = y[9:12]
    y[0:3] = o + R.apply(y[0:3] - o)
    y[3:7] = (R * Rotation.from_quat(y[3:7])).as_quat()  # xyzw, as robosuite
    y[12:16] = (R * Rotation.from_quat(y[12:16])).as_quat()
    return y


@pytest.mark.parametrize("frame", ["object", "object_pose"])
def test_object_pose_frame_turns_the_demo_pose_with_the_object(lift_file, frame):
    """Frame "object_pose" (the paper's relative frame, appendix C.1, with the object's
    rotation): where this scene is κ's scene turned about the object, the eef at κ's
    pose relative to its object has nothing to correct; the translation-only frame
    "object" still pulls toward κ's world orientation and offset."""
    import dataclasses

    pol, d = _fitted(lift_file, k=1, lambda1=0.0, lambda2=1.0, attraction_frame=frame)
    kappa = d.observations[0][3].astype(np.float64)  # gripper open: the approach
    X = _turned_about_the_object(kappa, 0.4)[None]
    q = pol.policy_.query(pol.adapter_.features(X))
    q = dataclasses.replace(q, demo=np.zeros((1, 1), np.int64), index=np.full((1, 1), 3.0),
                            point=kappa[None, None])  # fmt: skip
    pull = pol.adapter_.compose(pol.policy_, X, np.zeros((1, 7)), q)[0, :6]
    if frame == "object_pose":
        np.testing.assert_allclose(pull, 0.0, atol=1e-9)
    else:
        assert np.abs(pull[3:6]).max() > 0.1  # 0.4 rad back toward κ's world orientation
    # holding (κ's cube grasped): the turn that brings this cube to κ's orientation
    held = int(np.flatnonzero(pol.adapter_.hold_)[0])
    start = int(pol.policy_.demos_.starts[0])
    assert held < int(pol.policy_.demos_.ends[0])
    kappa = pol.policy_.demos_.states[held].astype(np.float64)
    X = _turned_about_the_object(kappa, 0.4)[None]
    q = dataclasses.replace(q, index=np.full((1, 1), float(held - start)),
                            point=kappa[None, None])  # fmt: skip
    rot = pol.adapter_.compose(pol.policy_, X, np.zeros((1, 7)), q)[0, 3:6]
    # (the eef turned with the cube: κ's world orientation asks for the same turn)
    np.testing.assert_allclose(rot, [0.0, 0.0, -0.4 / ROT_SCALE], atol=1e-6)


def test_the_rotation_pull_has_its_own_gain(lift_file):
    """lambda2_rotation scales the pull toward κ's orientation alone: the position pull
    keeps λ2 (unset, the rotation takes λ2 too); bad values are refused by name."""
    from scipy.spatial.transform import Rotation

    from gpi.control import GPIParams

    x = np.asarray(read_robomimic(lift_file[0], obs_keys=OBS_KEYS).observations[0][10], float)
    x[:3] += [0.01, -0.01, 0.005]
    x[3:7] = (Rotation.from_euler("z", 0.2) * Rotation.from_quat(x[3:7])).as_quat()
    one, _ = _fitted(lift_file, k=1, lambda1=0.0, lambda2=0.1)
    three, _ = _fitted(lift_file, k=1, lambda1=0.0, lambda2=0.1, lambda2_rotation=0.3)
    a1, a3 = one.explain(x), three.explain(x)
    assert np.abs(a1["action"][3:6]).max() > 0.01  # a rotation to correct
    np.testing.assert_allclose(a3["action"][3:6], 3.0 * a1["action"][3:6], rtol=1e-9)
    np.testing.assert_array_equal(a3["action"][:3], a1["action"][:3])
    np.testing.assert_allclose(a3["rotation_attraction"], 3.0 * a1["rotation_attraction"])
    assert GPIParams(lambda2=0.2).rotation_gain == 0.2
    with pytest.raises(ValueError, match="lambda2_rotation"):
        GPIParams(lambda2_rotation=-1.0)


def test_suppression_needs_one_env_and_clears_on_reset(lift_file):
    pol, d = _fitted(lift_file, k=1, suppress_steps=3)
    x = d.observations[0][3]
    a1 = pol.act(x)
    a2 = pol.act(x)  # κ of the first call is left out: another state answers
    assert not np.array_equal(a1, a2)
    pol.reset()
    np.testing.assert_array_equal(pol.act(x), a1)
    with pytest.raises(ValueError, match="one row per env"):
        pol.act(np.stack([x, x]))


def test_sweep_of_robomimic_runs_through_the_one_sweep(lift_file, tmp_path):
    from gpi.eval.sweep import sweep
    from gpi.tasks.robomimic.tune import robomimic_sweep_task

    task = robomimic_sweep_task("lift", str(lift_file[0]))
    out = tmp_path / "s.json"
    axes = [("k,beta", [{"k": 3, "beta": 1.0}, {"k": 1}])]
    res = sweep(task, out, axes=axes, seeds=(300000, 300001), workers=1, max_steps=20,
                log=lambda *_: None)  # fmt: skip
    record = json.loads(out.read_text())
    assert len(record["runs"]) == 2 and record["runs"][0]["avg_max_reward"] is None
    assert res["chosen"]["k"] in (1, 3)
    md = out.with_suffix(".md").read_text()
    assert "robomimic lift sweep" in md and "| 1 | k,beta |" in md
    with pytest.raises(ValueError, match="never tune"):
        sweep(task, out, axes=axes, seeds=(GEN, GEN + 1), workers=1)


def test_latency_bench_rows(lift_file, monkeypatch):
    import gpi.bench.engine
    from gpi.bench.robomimic import run_robomimic_bench
    from gpi.tasks.robomimic.policy import ARM_PRESETS
    from gpi.tasks.robomimic.runner import load_arm_demos

    clock = FakeClock()
    monkeypatch.setattr(gpi.bench.engine, "time", clock)
    r = run_robomimic_bench({"lift": str(lift_file[0])}, calls=20, sizes=(2, 4),
                            log=lambda *_: None)  # fmt: skip
    rows = r["rows"]
    assert [(x["policy"], x["n_demos"]) for x in rows] == [
        ("gpi", 2), ("knn", 2), ("gpi", 4), ("knn", 4)
    ]  # fmt: skip
    assert rows[0]["backend"] == "blocks" and rows[1]["backend"] == "numpy"
    # each row: exactly `calls` timed calls (warm-up untimed), their percentiles in µs
    assert r["calls"] == 20 and clock.reads == 2 * 20 * len(rows)
    for j, row in enumerate(rows):
        us = 4.0 * np.arange(20 * j, 20 * (j + 1)) + 1
        assert row["act_p50_us"] == pytest.approx(np.percentile(us, 50), rel=1e-6), row
        assert row["act_p99_us"] == pytest.approx(np.percentile(us, 99), rel=1e-6), row
        # the sizes and bytes are those of the policy fitted on the first n demos
        demos, _ = load_arm_demos("lift", str(lift_file[0]), row["n_demos"])
        fresh = (ArmGPI if row["policy"] == "gpi" else ArmKNN)("lift", ARM_PRESETS["lift"])
        fresh.fit(demos)
        assert row["n_states"] == sum(len(o) for o in demos.observations)
        assert row["policy_bytes"] == fresh.nbytes, row
    # kNN keeps every demo state and action in float64, nothing else
    knn = ArmKNN("lift", ARM_PRESETS["lift"]).fit(load_arm_demos("lift", str(lift_file[0]), 4)[0])
    width = knn.policy_.states_.shape[1] + knn.policy_.actions_.shape[1]
    assert rows[3]["policy_bytes"] == 8 * rows[3]["n_states"] * width


def test_diffusion_policy_trains_on_the_arm_demos_and_runs_in_the_harness(lift_file, tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("diffusers")
    from gpi.baselines.diffusion import DiffusionPolicy, DPConfig, train_diffusion_policy
    from gpi.eval.harness import evaluate

    d = read_robomimic(lift_file[0], obs_keys=OBS_KEYS)
    cfg = DPConfig(epochs=1, batch_size=64, warmup_steps=1, step_embed_dim=16)
    train_diffusion_policy(d.observations, d.actions, tmp_path / "dp", cfg, progress=False,
                           observe=None)  # fmt: skip
    dp = DiffusionPolicy.load(tmp_path / "dp")
    assert (dp.config.obs_dim, dp.config.action_dim) == (19, 7)  # set from the data
    assert dp.plan(np.stack([d.observations[0][:2]])).shape == (1, 16, 7)
    spec = {"task": "lift", "policy": "dp", "checkpoint": str(tmp_path / "dp")}
    r = evaluate("robomimic", spec, (300000, 300001), max_steps=10, progress=False)
    assert r["policy"]["name"] == "dp" and r["policy"]["trained_epochs"] == 1
    assert r["per_episode"][0]["steps"] == 10  # untrained: no success in 10 steps


def test_the_demos_flag_names_each_tasks_default_count():
    """`--demos`' help says how many scripted demos each task's default file holds
    (Square's 600, not the 300 it said before)."""
    from gpi.cli import build_parser
    from gpi.tasks.robomimic.generate import DEFAULT_DEMOS

    rm = (build_parser()._subparsers._group_actions[0].choices["eval"]
          ._subparsers._group_actions[0].choices["robomimic"])  # fmt: skip
    (demos,) = [a for a in rm._actions if a.dest == "demos"]
    for task, n in DEFAULT_DEMOS.items():
        assert f"{task} {n}" in demos.help
    assert "default: 300 scripted" not in demos.help


def test_eval_robomimic_flags_change_the_preset_fields_they_name():
    """Every ArmConfig axis of the sweep can be set from `gpi eval robomimic`."""
    from gpi.cli import build_parser
    from gpi.cli.runs import demo_task_spec
    from gpi.tasks.robomimic.tune import ROBOMIMIC_AXES

    args = build_parser().parse_args(
        ["eval", "robomimic", "--task", "can", "--stationary-tol", "0.2",
         "--relative-quat", "chord", "--gripper", "binary"]
    )  # fmt: skip
    config = demo_task_spec(args, ARM_PRESETS)["config"]
    assert config == {"stationary_tol": 0.2, "relative_quat": "chord", "gripper": "binary"}
    flags = {a.dest for a in build_parser()._subparsers._group_actions[0].choices["eval"]
             ._subparsers._group_actions[0].choices["robomimic"]._actions}  # fmt: skip
    for _, values in ROBOMIMIC_AXES:
        for v in values:
            assert set(v) <= flags, f"no flag for {sorted(set(v) - flags)}"


_LIFT_DECLARATION = """
name = "robomimic-lift"
[[state]]
name = "eef"
key = "observations"
index = "0-6"
kind = "pose3d"
quat_order = "xyzw"
[[state]]
name = "fingers"
key = "observations"
index = [7, 8]
kind = "gripper"
[[state]]
name = "cube"
key = "observations"
index = "9-15"
kind = "pose3d"
quat_order = "xyzw"
[[state]]
name = "gripper_to_cube"
key = "observations"
index = "16-18"
[action]
key = "actions"
kind = "delta"
drives = ["eef", "-"]
position_scale = 0.05
rotation_scale = 0.5
low = [-1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0]
high = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
[[metric]]
part = "eef"
coords = "position"
[[metric]]
part = "eef"
coords = "rotation"
metric = "quaternion"
weight = 0.05
[[metric]]
part = "fingers"
role = "robot"
[[metric]]
part = "cube"
coords = "position"
[[metric]]
part = "cube"
coords = "rotation"
metric = "quaternion"
weight = 0.05
[[metric]]
part = "gripper_to_cube"
[gpi]
k = 3
lambda2 = 0.1
projection = "sample"
[gpi.runtime]
suppress_steps = 2
"""

_OBJECT_FRAME = {"kind": "object", "object": "cube", "robot": "eef", "rotation": False,
                 "distance": False, "grasp_action": 6, "grasp_radius": 0.03}  # fmt: skip


@pytest.mark.parametrize("frame", ["world", "object"])
def test_the_declared_arm_acts_as_the_robomimic_adapter(lift_file, tmp_path, frame):
    """An end-effector pose driven by delta-pose actions (position / 5 cm, axis-angle /
    0.5 rad), a gripper command that follows the demos, and in the object frame the
    hold phases (the pull onto the cube's carried position once grasped): the
    declaration composes what `ArmGPI` does, action for action, step after step."""
    from gpi.data import load_demos
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DemoSet
    from gpi.declared import fit_declared
    from gpi.spec import TaskSpec, loads_toml
    from gpi.tasks.robomimic.policy import ARM_PRESETS, ArmGPI

    demos = load_demos(lift_file[0])
    cfg = ARM_PRESETS["lift"].replace(suppress_steps=2)
    spec = TaskSpec.from_dict(loads_toml(_LIFT_DECLARATION))
    if frame == "object":
        cfg = cfg.replace(attraction_frame="object")
        spec = spec.replace(frame=_OBJECT_FRAME)
    arm = ArmGPI("lift", cfg).fit(demos)
    npz = write_gpi_npz(DemoSet(demos.observations, demos.actions, "gpi-npz", "lift"),
                        tmp_path / "lift.npz")  # fmt: skip
    ctl = fit_declared(npz, spec)
    np.testing.assert_array_equal(ctl.policy_.demos_.states, arm.policy_.demos_.states)
    if frame == "object":
        np.testing.assert_array_equal(ctl.adapter_.hold_, arm.adapter_.hold_)
        assert ctl.adapter_.hold_.any()  # the demos grasp the cube
    rng = np.random.default_rng(0)
    X = np.concatenate(demos.observations)
    ctl.reset(seed=3)
    arm.reset(seed=3)
    for t in rng.choice(len(X), 40, replace=False):
        x = X[t] + rng.normal(0, 0.003, X.shape[1]) * (np.arange(X.shape[1]) < 3)
        np.testing.assert_array_equal(ctl.act(x), arm.act(x))


def test_the_shipped_lift_declaration_is_the_lift_preset(lift_file, tmp_path):
    """gpi/tasks/robomimic/lift.toml (its dataset keys renamed to the npz's) acts as
    ArmGPI with the `lift` preset, action for action."""
    from importlib import resources

    from conftest import npz_keys
    from gpi.data import load_demos
    from gpi.data.gpi_npz import write_gpi_npz
    from gpi.data.types import DemoSet
    from gpi.declared import fit_declared
    from gpi.spec import TaskSpec
    from gpi.tasks.robomimic.policy import ArmGPI

    demos = load_demos(lift_file[0])
    arm = ArmGPI("lift").fit(demos)
    with resources.as_file(resources.files("gpi.tasks.robomimic") / "lift.toml") as f:
        spec = TaskSpec.from_toml(f)
    spec = npz_keys(spec)
    npz = write_gpi_npz(DemoSet(demos.observations, demos.actions, "gpi-npz", "lift"),
                        tmp_path / "lift.npz")  # fmt: skip
    ctl = fit_declared(npz, spec)
    X = np.concatenate(demos.observations)
    ctl.reset(seed=0)
    arm.reset(seed=0)
    for t in np.random.default_rng(1).choice(len(X), 30, replace=False):
        np.testing.assert_array_equal(ctl.act(X[t]), arm.act(X[t]))


def test_generation_keeps_the_tasks_default_count(monkeypatch, tmp_path):
    """Square's default set is 600 demos (chosen on the tune seeds, docs/robomimic.md),
    the others' 300: `gpi data generate robomimic` without --keep keeps the task's count,
    as the default policy's first-use generation does."""
    import gpi.cli.data as data_cli
    from gpi.cli import main
    from gpi.tasks.robomimic.generate import DEFAULT_DEMOS
    from gpi.tasks.robomimic.runner import default_demos_path

    kept = {}

    def fake(task, out, seeds, n_keep=None, styles=True, progress=False):
        kept[task] = n_keep
        return {"episodes_kept": n_keep, "episodes_run": n_keep, "expert_success": 1.0}

    monkeypatch.setattr(data_cli, "generate_robomimic_demos", fake)
    for task in ("lift", "square"):
        out = tmp_path / f"{task}.hdf5"
        assert main(["data", "generate", "robomimic", "--task", task, "--out", str(out),
                     "--quiet"]) == 0  # fmt: skip
    assert kept == {"lift": 300, "square": 600} == {t: DEFAULT_DEMOS[t] for t in kept}
    assert default_demos_path("square").name == "square_scripted_600.hdf5"
