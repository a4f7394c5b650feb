"""Adroit hand: the shipped DAPG experts and the demonstrations they make."""

import json
from pathlib import Path

import numpy as np
import pytest

from gpi.tasks.adroit import ADROIT_TASKS, ExpertPolicy

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "adroit"


@pytest.mark.parametrize("task", sorted(ADROIT_TASKS))
def test_shipped_experts_match_the_published_arrays_and_forward_pass(task):
    expert = ExpertPolicy.load(task)
    meta = json.loads((SHARED / f"{task}_policy.json").read_text()) if SHARED.exists() else None
    if meta is not None:
        assert (expert.obs_dim, expert.act_dim) == (meta["obs_dim"], meta["act_dim"])
        z = np.load(SHARED / f"{task}_policy.npz", allow_pickle=False)
        obs = np.random.default_rng(0).normal(size=(3, expert.obs_dim)).astype(np.float32)
        x = (obs - z["in_shift"]) / (z["in_scale"] + 1e-8)
        x = np.tanh(x @ z["W0"].T + z["b0"])
        x = np.tanh(x @ z["W1"].T + z["b1"])
        mean = (x @ z["W2"].T + z["b2"]) * z["out_scale"] + z["out_shift"]
        np.testing.assert_allclose(expert.mean_action(obs), mean, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match=r"obs: expected \(\.\.\., "):
        expert.mean_action(np.zeros(expert.obs_dim + 1))
    with pytest.raises(ValueError, match="noise"):
        expert.act(np.zeros(expert.obs_dim), noise="uniform")


def test_unknown_task_is_named():
    with pytest.raises(ValueError, match="task: expected one of"):
        ExpertPolicy.load("knife")


pytest.importorskip("gymnasium_robotics")

from gpi.tasks.adroit import (  # noqa: E402
    generate_adroit_demos,
    load_adroit_demos,
    save_adroit_demos,
)


def test_the_door_expert_makes_successful_demonstrations(tmp_path):
    demos = generate_adroit_demos("door", 3, seed=0, noise="mean", progress=False)
    assert demos.n_episodes == 3 and demos.info["success"].all()
    assert demos.observations[0].shape == (200, 39) and demos.actions[0].shape == (200, 28)
    save_adroit_demos(demos, tmp_path / "door.npz")
    again = load_adroit_demos(tmp_path / "door.npz")
    assert again.info["adroit_task"] == "door" and again.n_steps == demos.n_steps
    np.testing.assert_array_equal(again.actions[2], demos.actions[2])
    np.testing.assert_array_equal(again.extras["rewards"][1], demos.extras["rewards"][1])
    assert again.info["noise"] == "mean" and again.info["success"].tolist() == [True] * 3


def test_failed_episodes_are_dropped_unless_kept(tmp_path):
    from gpi.cli import main

    out = tmp_path / "pen.npz"
    argv = [
        "data",
        "generate",
        "adroit",
        "--task",
        "pen",
        "--episodes",
        "4",
        "--seed",
        "0",
        "--keep-failed",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    kept = load_adroit_demos(out)
    assert kept.n_episodes == 4 and kept.info["attempts"] == 4
    only = generate_adroit_demos("pen", 2, seed=0, progress=False)
    assert only.info["success"].all() and only.n_episodes == 2


@pytest.mark.skipif(not (SHARED / "door_human_demos.npz").exists(), reason="needs ../shared")
def test_door_human_demonstrations_load():
    from gpi.tasks.adroit import load_door_human_demos

    demos = load_door_human_demos(SHARED / "door_human_demos.npz")
    assert len(demos.observations) == 25 and demos.n_steps == 6729
    assert all(o.shape[1] == 39 for o in demos.observations)


def _write_bad(path, arrays):
    np.savez(path, **arrays)
    return path


def test_corrupted_expert_files_give_clear_errors(tmp_path):
    z = dict(np.load(SHARED / "door_policy.npz")) if SHARED.exists() else None
    if z is None:
        z = dict(ExpertPolicy.load("door").a)
    ok = ExpertPolicy.from_file(_write_bad(tmp_path / "ok.npz", z))
    np.testing.assert_allclose(
        ok.mean_action(np.zeros(39)), ExpertPolicy.load("door").mean_action(np.zeros(39))
    )
    (tmp_path / "trunc.npz").write_bytes((tmp_path / "ok.npz").read_bytes()[:500])
    with pytest.raises(ValueError, match="not a readable .npz expert policy"):
        ExpertPolicy.from_file(tmp_path / "trunc.npz")
    with pytest.raises(ValueError, match="no such expert policy file"):
        ExpertPolicy.from_file(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match=r"missing arrays \['W2'\]"):
        ExpertPolicy.from_file(
            _write_bad(tmp_path / "a.npz", {k: v for k, v in z.items() if k != "W2"})
        )
    with pytest.raises(ValueError, match=r"b1 has shape \(31,\), expected \(32,\)"):
        ExpertPolicy.from_file(_write_bad(tmp_path / "b.npz", {**z, "b1": z["b1"][:31]}))
    nan = z["W0"].copy()
    nan[0, 0] = np.nan
    with pytest.raises(ValueError, match=r"\['W0'\] contain NaN or inf"):
        ExpertPolicy.from_file(_write_bad(tmp_path / "c.npz", {**z, "W0": nan}))


@pytest.mark.parametrize("task", sorted(ADROIT_TASKS))
def test_named_joint_indices_are_the_actuated_joints_in_the_observation(task):
    """Each actuator's joint value appears in the observation at the named index
    (random joint values, forward kinematics, the env's own _get_obs)."""
    import mujoco

    from gpi.tasks.adroit import ADROIT_JOINTS, make_adroit_env

    env = make_adroit_env(task)
    u = env.unwrapped
    env.reset(seed=0)
    m, d = u.model, u.data
    d.qpos[:] = np.random.default_rng(1).uniform(-0.3, 0.3, m.nq)
    mujoco.mj_forward(m, d)
    obs = u._get_obs()
    adr = m.jnt_qposadr[m.actuator_trnid[:, 0]]
    joints = ADROIT_JOINTS[task]
    assert len(joints) == m.nu == env.action_space.shape[0]
    for a, j in enumerate(joints):
        if j is None:  # not observed anywhere
            assert not np.any(np.isclose(obs, d.qpos[adr[a]], atol=1e-12))
        else:
            assert obs[j] == d.qpos[adr[a]]
    env.close()


def test_cached_default_demos_are_a_prefix_of_a_larger_generation(tmp_path):
    from gpi.tasks.adroit import default_adroit_demos

    four = generate_adroit_demos("pen", 4, seed=0, progress=False)
    two = generate_adroit_demos("pen", 2, seed=0, progress=False)
    for a, b in zip(two.actions, four.actions[:2]):
        np.testing.assert_array_equal(a, b)
    save_adroit_demos(four, tmp_path / "adroit" / "pen_expert_seed0_4.npz")
    cut = default_adroit_demos("pen", 2, seed=0, cache_dir=tmp_path, progress=False)
    assert len(cut.observations) == 2
    np.testing.assert_array_equal(cut.observations[1], two.observations[1])


def test_gpi_attraction_acts_on_joints_in_action_units(tmp_path):
    from gpi.tasks.adroit import ADROIT_JOINTS, AdroitConfig, AdroitGPI, action_ranges

    demos = generate_adroit_demos("door", 3, seed=0, progress=False)
    cfg = AdroitConfig().replace(k=2, lambda2=0.5, backend="numpy")
    pol = AdroitGPI("door", cfg).fit(demos)
    _, half = action_ranges("door")
    obs = demos.observations[1][60] + np.random.default_rng(0).normal(0, 0.02, 39)
    e = pol.explain(obs)
    q = obs[:27]
    point_q = e["point"][:, :27] * pol.scale_[:27] + pol.mean_[:27]  # back to radians
    expected = 0.5 * (point_q - q) / half[1:]
    np.testing.assert_allclose(e["attraction"][:, 1:], expected, atol=1e-9)
    np.testing.assert_allclose(e["attraction"][:, 0], 0.0)  # the unobserved arm slide
    assert ADROIT_JOINTS["door"][0] is None
    total = np.sum(e["weight"][:, None] * (e["progression"] + e["attraction"]), axis=0)
    np.testing.assert_allclose(pol.act(obs), np.clip(total, -1, 1))
    # standardisation is on the demos; the progression is the demos' clipped command
    assert np.all(np.abs(e["progression"]) <= 1.0 + 1e-12)
    d = pol.policy_.demos_
    flat = np.rint(e["index"] + d.starts[e["demo"]]).astype(int)  # K = 2, sample projection
    np.testing.assert_allclose(e["progression"], d.actions[flat], rtol=0, atol=1e-6)
    pol.save(tmp_path / "door_gpi.npz")
    again = AdroitGPI.load(tmp_path / "door_gpi.npz")
    np.testing.assert_array_equal(again.act(obs), pol.act(obs))


def test_eval_adroit_door_writes_a_valid_results_json(tmp_path, capsys):
    from gpi.cli import main

    demos = generate_adroit_demos("door", 5, seed=0, progress=False)
    save_adroit_demos(demos, tmp_path / "door.npz")
    out = tmp_path / "results.json"
    argv = ["eval", "adroit", "--task", "door", "--demos", str(tmp_path / "door.npz")]
    argv += ["--seed", "1000000", "--episodes", "3", "--backend", "numpy", "--out", str(out)]
    assert main([*argv, "--quiet"]) == 0
    r = json.loads(out.read_text())
    assert r["task"] == "adroit" and r["adroit_task"] == "door" and r["protocol"] == "custom"
    assert r["seeds"] == [1000000, 1000003] and r["n_episodes"] == 3
    assert [e["seed"] for e in r["per_episode"]] == [1000000, 1000001, 1000002]
    for key in ("pc_success", "pc_success_ci95", "pc_success_strict", "latency_us", "policy_bytes"):
        assert key in r
    assert 0 <= r["pc_success_ci95"][0] <= r["pc_success"] <= r["pc_success_ci95"][1] <= 100
    assert r["pc_success_strict"] <= r["pc_success"]
    assert r["policy"]["n_demos"] == 5 and r["policy"]["demo_seeds"] == [0, 5]
    assert all(e["steps"] == 200 for e in r["per_episode"])
    assert r["latency_us"]["p50"] > 0 and r["policy_bytes"] > 5 * 200 * 39 * 4
    # evaluation seeds may not overlap the demos' generation seeds
    bad = [a if a != "1000000" else "3" for a in argv]
    assert main([*bad, "--quiet"]) == 2
    assert "overlap the seeds the demos were generated from (0:5)" in capsys.readouterr().err
    (tmp_path / "junk.npz").write_text("not a zip")
    for missing in ("junk.npz", "none.npz"):
        assert main(["eval", "adroit", "--task", "door", "--demos", str(tmp_path / missing)]) == 2
        assert "--demos: " in capsys.readouterr().err


def test_suppression_moves_a_stalled_query_on_and_resets_per_episode():
    from gpi.tasks.adroit import AdroitConfig, AdroitGPI

    demos = generate_adroit_demos("door", 2, seed=0, progress=False)
    pol = AdroitGPI("door", AdroitConfig().replace(suppress_steps=1, backend="numpy")).fit(demos)
    obs = demos.observations[0][50]
    first = pol.act(obs)
    # κ = the state itself (float32 storage: equal to rounding)
    np.testing.assert_allclose(first, np.clip(demos.actions[0][50], -1, 1), atol=1e-5)
    assert not np.allclose(pol.act(obs), first)  # that state is suppressed now
    pol.reset(seed=0)
    np.testing.assert_array_equal(pol.act(obs), first)


def test_the_declared_door_acts_as_adroits_policy_and_runs_through_env(tmp_path):
    """Adroit Door as a declaration (gpi/tasks/adroit/door.toml: normalised joint targets
    with each actuator's half range as the action's scale, the unobserved arm slide
    driving nothing, observations standardised on the demos, success that does not end
    the episode): AdroitGPI's actions bit for bit, and `gpi eval env:AdroitHandDoor-v1`
    gives `gpi eval adroit`'s episodes."""
    from importlib import resources

    from conftest import npz_keys
    from gpi.declared import fit_declared, save_declared
    from gpi.eval.harness import evaluate
    from gpi.spec import TaskSpec
    from gpi.tasks.adroit import AdroitGPI
    from gpi.tasks.adroit.generate import save_adroit_demos

    demos = generate_adroit_demos("door", 4, seed=0, progress=False)
    ref = AdroitGPI("door").fit(demos)
    with resources.as_file(resources.files("gpi.tasks.adroit") / "door.toml") as f:
        spec = TaskSpec.from_toml(f)
    spec = npz_keys(spec)
    save = tmp_path / "demos.npz"
    save_adroit_demos(demos, save)
    ctl = fit_declared(save, spec)
    X = np.concatenate(demos.observations)
    ctl.reset(seed=2)
    ref.reset(seed=2)
    for t in np.random.default_rng(0).choice(len(X), 25, replace=False):
        np.testing.assert_array_equal(ctl.act(X[t]), ref.act(X[t]))
    save_declared(tmp_path / "p.npz", ctl)
    seeds = (1_000_000, 1_000_002)
    mine = evaluate("env", {"policy_file": str(tmp_path / "p.npz"), "render": False}, seeds,
                    max_steps=200, progress=False, workers=1)  # fmt: skip
    theirs = evaluate("adroit", {"task": "door", "demos": str(save)}, seeds, max_steps=200,
                      progress=False, workers=1)  # fmt: skip
    keys = ("seed", "success", "steps")
    assert [{k: e[k] for k in keys} for e in mine["per_episode"]] == [
        {k: e[k] for k in keys} for e in theirs["per_episode"]
    ]
    assert all(e["steps"] == 200 for e in mine["per_episode"])  # success does not end it


def test_a_door_failure_is_named_by_how_far_it_got():
    from gpi.tasks.adroit.failures import door_failure_cause

    assert door_failure_cause(0.08, 0.0, 0.0) == "never reached the handle"
    assert door_failure_cause(0.03, 0.5, 0.0) == "reached the handle, latch not turned"
    assert door_failure_cause(0.02, 1.7, 0.4) == "latch turned, door not pulled open"


def test_a_failure_rerun_rebuilds_the_recorded_gpi_parameters(monkeypatch):
    """The failure analyses rerun a results file's policy: its nested `gpi` record (β,
    the runtime's horizon) is part of it. They dropped it and reran the preset, so a
    file evaluated with other parameters was analysed with the wrong policy."""
    import gpi.tasks.adroit.failures as failures
    from gpi.tasks.adroit.policy import ADROIT_PRESETS, AdroitConfig

    cfg = ADROIT_PRESETS["door"].replace(beta=3.0, horizon=20)
    policy = {"name": "gpi", "adroit_task": "door", **cfg.to_dict(), "n_demos": 25,
              "demos": "../shared/data/adroit/door_human_demos.npz"}  # fmt: skip
    assert AdroitConfig.from_dict(AdroitConfig.recorded(policy)) == cfg
    seen = {}

    class Runner:
        def __init__(self, spec):
            seen["config"] = ADROIT_PRESETS["door"].replace(**spec["config"])

    monkeypatch.setattr(failures, "AdroitEpisodeRunner", Runner)
    monkeypatch.setattr(failures, "rerun_watched", lambda *a, **k: [])
    failures.door_failure_causes({"adroit_task": "door", "policy": policy, "per_episode": []})
    assert seen["config"].gpi == cfg.gpi
