"""Ablation studies: the grids the paper names, the study runner's files and resume,
the diversity measure, and the verdicts that put our finding beside the paper's."""

import json

import numpy as np
import pytest

import gpi.eval.study as study_mod
from gpi.cli import main
from gpi.eval.study import Study, StudyPoint, run_study, trajectory_diversity
from gpi.tasks.pusht import PUSHT_PRESETS
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS as PROTOCOLS
from gpi.tasks.pusht.studies import PUSHT_STUDIES, demo_subsets, pusht_study

STUDY_SEEDS = PROTOCOLS["study"].seeds


# -- the diversity measure ----------------------------------------------------------------
def test_diversity_is_zero_for_identical_paths_and_the_offset_for_shifted_ones():
    t = np.linspace(0, 1, 50)[:, None]
    path = np.hstack([100 * t, 50 * t**2])
    assert trajectory_diversity([path, path.copy(), path.copy()]) == 0.0
    shifted = path + np.array([3.0, 4.0])
    assert trajectory_diversity([path, shifted]) == pytest.approx(5.0)


def test_diversity_resamples_by_arc_length_so_sampling_rate_does_not_matter():
    # the same straight path walked in 10 and in 300 steps (episodes differ in length)
    slow = np.stack([np.linspace(0, 200, 300), np.zeros(300)], axis=1)
    fast = np.stack([np.linspace(0, 200, 10), np.zeros(10)], axis=1)
    assert trajectory_diversity([slow, fast]) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="at least two"):
        trajectory_diversity([slow])


# -- the grids ----------------------------------------------------------------------------
def _flat(point) -> dict:
    """A study point's config, every field by its own name."""
    from gpi.tasks.pusht import PushTConfig

    return PushTConfig.from_dict(point.spec["config"]).flat()


def test_every_study_is_the_papers_grid_on_the_study_seeds():
    assert set(PUSHT_STUDIES) == {"horizon", "k-frame", "demos", "noise", "lambdas", "subsample"}
    tuned = PUSHT_PRESETS["tuned"]
    h = pusht_study("horizon")
    ours = [p for p in h.points if p.series == "ours"]
    assert [p.x for p in ours] == [1, 2, 4, 8, 16]
    assert [_flat(p)["horizon"] for p in ours] == [1, 2, 4, 8, 16]
    assert {_flat(p)["horizon_mode"] for p in ours} == {"ours"}
    kf = pusht_study("k-frame")
    assert sorted((p.x, p.series) for p in kf.points) == sorted(
        (k, f) for k in (1, 3, 5, 10) for f in ("relative", "absolute", "relative-action")
    )
    lam = pusht_study("lambdas")
    grid = {(_flat(p)["lambda1"], _flat(p)["lambda2"]) for p in lam.points}
    assert grid == {(a, b) for a in (0, 0.5, 1, 1.5, 2) for b in (0, 0.5, 1, 1.5, 1.9)}
    noise = pusht_study("noise")
    noise_ours = [p for p in noise.points if not p.name.endswith(",authors")]
    assert [p.x for p in noise_ours] == [0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2]
    for p in noise_ours:  # constant: no annealing; 10 initial states x 8 policy seeds
        rt = _flat(p)
        assert rt["noise_start"] == rt["noise_end"] == p.x
        assert p.seeds == (STUDY_SEEDS[0], STUDY_SEEDS[0] + 10) and p.policy_seeds == 8
    sub = pusht_study("subsample")
    sub_ours = [p for p in sub.points if not p.name.endswith(",authors")]
    assert [_flat(p)["subsample"] for p in sub_ours] == [0.25, 0.5, 0.75, 1]
    for s in (h, kf, lam, sub):
        for p in s.points:
            variant = p.name.endswith(("authors", "relative-action"))
            assert p.seeds == (STUDY_SEEDS[0], STUDY_SEEDS[0] + (50 if variant else 100))
            # everything else from the tuned preset
            cfg = _flat(p)
            base = tuned.flat()
            for k in ("w_angle", "beta", "projection"):
                assert cfg[k] == base[k]


def test_demo_subsets_are_random_distinct_and_reproducible():
    subsets = demo_subsets(206, 25, 5)
    assert len(subsets) == 5 and all(len(s) == 25 == len(set(s)) for s in subsets)
    assert all(s == sorted(s) and 0 <= s[0] and s[-1] < 206 for s in subsets)
    assert len({tuple(s) for s in subsets}) == 5
    assert demo_subsets(206, 25, 5) == subsets
    assert demo_subsets(206, 206, 5) == [list(range(206))]  # the whole set once
    demos = pusht_study("demos")
    sizes = {}
    for p in demos.points:
        n = len(p.spec.get("demo_episodes") or range(206))
        sizes.setdefault((p.series, n), 0)
        sizes[(p.series, n)] += 1
    for frame in ("relative", "absolute"):
        assert [sizes[(f"human, {frame}", n)] for n in (10, 25, 50, 100, 206)] == [5, 5, 5, 5, 1]


def test_demos_study_adds_generated_rounds_cumulatively(tmp_path):
    from gpi.data.replay import write_replay_buffer

    files = []
    for r, n_eps in enumerate((4, 8)):
        lengths = np.full(n_eps, 20)
        states = np.random.default_rng(r).uniform(100, 400, (lengths.sum(), 5)).astype("f4")
        path = write_replay_buffer(
            tmp_path / f"round{r}.zarr",
            {"state": states, "action": states[:, :2]},
            np.cumsum(lengths),
        )
        files.append(str(path))
    study = pusht_study("demos", generated=[files[:1], files])  # the rounds so far
    pts = [p for p in study.points if p.series.startswith("human +")]
    pts = [p for p in pts if p.series.endswith("relative")]
    assert [len(p.spec["extra_demos"]) for p in pts] == [1, 1, 1, 2, 2, 2]
    assert [p.x - 25650 for p in pts] == [20, 40, 80, 120, 160, 240]
    pts = [p for p in pts if p.series.endswith("relative")]
    assert [p.spec["extra_episodes"] for p in pts] == [1, 2, 4, 6, 8, 12]
    assert {p.series for p in pts} == {
        "human + round0, relative",
        "human + round0 + round1, relative",
    }
    # the same sets in the absolute frame too
    absolute = [p for p in study.points if p.series.startswith("human +") and p not in pts]
    assert {_flat(p)["frame"] for p in absolute} == {"world"} and len(absolute) == 6
    # a set of its own: the second file alone
    alone = [
        p for p in pusht_study("demos", generated=[files[1:]]).points if p.spec.get("extra_demos")
    ]
    assert [p.spec["extra_episodes"] for p in alone] == [2, 4, 8] * 2  # both frames


# -- running, files, resume ----------------------------------------------------------------
def _tiny_study(sigmas=(0.0, 0.05), policy_seeds=3) -> Study:
    base = PUSHT_PRESETS["tuned"]
    pts = []
    for s in sigmas:
        cfg = base.replace(noise_start=s, noise_end=s)
        pts.append(
            StudyPoint(
                f"sigma={s:g}", s, "tuned", {"noise": s}, {"config": cfg.to_dict()},
                (STUDY_SEEDS[0], STUDY_SEEDS[0] + 1), policy_seeds,
            )
        )  # fmt: skip
    return Study(
        name="tiny-noise", task="pusht", title="tiny", xlabel="sigma", points=pts,
        metrics=("pc_success", "diversity_px"), diversity=True,
    )  # fmt: skip


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    summary = run_study(_tiny_study(), out, progress=False, log=None, workers=1)
    return out, summary


def test_study_writes_a_results_file_per_point_summary_table_and_figure(tiny_run):
    out, summary = tiny_run
    for name in ("sigma=0", "sigma=0.05"):
        r = json.loads((out / "points" / f"{name}.json").read_text())
        assert r["protocol"] == "study" and r["task"] == "pusht"
        assert r["n_episodes"] == 3 and len(r["per_episode"]) == 3
        assert r["study_point"]["point"] == name
    assert (out / "figure.png").stat().st_size > 10_000
    table = (out / "table.md").read_text()
    assert "sigma=0.05" in table and "diversity" in table
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))


def test_noise_makes_rollouts_from_one_initial_state_differ(tiny_run):
    _, summary = tiny_run
    by = {r["point"]: r for r in summary["points"]}
    # without noise the policy is deterministic: the policy seeds give one path
    assert by["sigma=0"]["diversity_px"] == 0.0
    assert by["sigma=0.05"]["diversity_px"] > 1.0


def test_resume_skips_points_already_done_and_reruns_changed_ones(tiny_run, monkeypatch):
    out, summary = tiny_run
    calls = []
    real = study_mod.evaluate

    def counting(*a, **k):
        calls.append(a[2])
        return real(*a, **k)

    monkeypatch.setattr(study_mod, "evaluate", counting)
    again = run_study(_tiny_study(), out, resume=True, progress=False, log=None, workers=1)
    assert calls == [] and again["points"] == summary["points"]
    # one more policy seed: the same names, other points; both run again
    run_study(_tiny_study(policy_seeds=2), out, resume=True, progress=False, log=None, workers=1)
    assert len(calls) == 2


# -- verdicts ------------------------------------------------------------------------------
def _summary(rows, groups=()):
    return {"points": rows, "groups": list(groups)}


def _row(point, x, s, lo, hi, series="ours", reward=None, **extra):
    r = reward if reward is not None else (s / 100, lo / 100, hi / 100)
    return {"point": point, "x": x, "series": series, "pc_success": s,
            "pc_success_ci95": [lo, hi], "avg_max_reward": r[0],
            "avg_max_reward_ci95": [r[1], r[2]], **extra}  # fmt: skip


def test_verdicts_check_the_papers_claims():
    h = pusht_study("horizon")
    flat = _summary([_row(f"H={x}", x, 70, 60, 80) for x in (1, 2, 4, 8, 16)])
    assert h.verdict(flat)[0] is True
    falls = _summary([_row("H=1", 1, 70, 60, 80), _row("H=16", 16, 20, 12, 30)])
    agree, ours = h.verdict(falls)
    assert agree is False and "20%" in ours
    noise = pusht_study("noise")
    rows = [
        _row(f"s={x}", x, s, s - 5, s + 5, diversity_px=d)
        for x, s, d in ((0, 70, 0.0), (0.05, 40, 50.0), (0.2, 5, 120.0))
    ]
    assert noise.verdict(_summary(rows))[0] is True
    sub = pusht_study("subsample")
    same = _summary([_row(f"f={x}", x, 70, 60, 80) for x in (0.25, 0.5, 1.0)])
    assert sub.verdict(same)[0] is False  # ties: all demos is as good
    within = _summary([_row("f=0.5", 0.5, 75, 65, 84), _row("f=1", 1.0, 70, 60, 80)])
    assert sub.verdict(within)[0] is None


def test_every_verdict_is_stated_on_success_and_on_reward():
    h = pusht_study("horizon")
    # success falls with H, reward stays: disagree on one metric, agree on the other
    rows = [
        _row("H=1", 1, 70, 60, 80, reward=(0.99, 0.98, 1.0)),
        _row("H=16", 16, 20, 12, 30, reward=(0.985, 0.97, 0.995)),
        _row("H=1,authors", 1, 50, 40, 60, series="authors' horizon"),
        _row("H=16,authors", 16, 10, 5, 18, series="authors' horizon"),
    ]
    assert h.verdict(_summary(rows), "pc_success")[0] is False
    agree, ours = h.verdict(_summary(rows), "avg_max_reward")
    assert agree is True and "0.985" in ours and "authors' horizon" in ours
    kf = pusht_study("k-frame")
    rows = [_row(f"K={k},{f}", k, s, s - 8, s + 8, series=f)
            for f, s in (("relative", 60), ("absolute", 50), ("relative-action", 10))
            for k in (1, 3)]  # fmt: skip
    agree, ours = kf.verdict(_summary(rows), "pc_success")
    assert agree is True and "relative-action" in ours  # the variant reported, not judged


# -- command line ---------------------------------------------------------------------------
def test_study_cli_lists_studies_and_checks_its_options(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["study", "pusht", "--help"])
    text = capsys.readouterr().out
    for name in PUSHT_STUDIES:
        assert name in text
    assert main(["study", "pusht", "--study", "horizon", "--address", "1.2.3.4:6379",
                 "--out", str(tmp_path / "s")]) == 2  # fmt: skip
    assert "only with the ray executor" in capsys.readouterr().err
    assert main(["study", "pusht", "--study", "horizon", "--generated", str(tmp_path / "x"),
                 "--out", str(tmp_path / "s")]) == 2  # fmt: skip
    assert "no such file" in capsys.readouterr().err


def test_study_report_puts_each_finding_beside_its_figure(tiny_run, tmp_path):
    out, _ = tiny_run
    summary = json.loads((out / "summary.json").read_text())
    summary["paper"] = "P says."
    summary["findings"] = {
        "pc_success": {"paper": "P says.", "ours": "we saw.", "agree": False},
        "avg_max_reward": {"paper": "P says.", "ours": "we saw more.", "agree": None},
    }
    (out / "summary.json").write_text(json.dumps(summary))
    doc = tmp_path / "docs" / "studies.md"
    assert main(["study", "report", str(out), "--out", str(doc)]) == 0
    text = doc.read_text()
    assert "**Paper:** P says." in text and "we saw. (**disagree**)" in text
    assert "we saw more. (**inconclusive**)" in text
    # the verdict table: study x preset x metric
    assert "| tiny | base | pc_success | **disagree** | we saw. |" in text
    # the figure is copied beside the page (a site serves only its own folder)
    figure = f"figures/studies/{out.parent.name}_{out.name}.png"
    assert f"]({figure})" in text and "sigma=0.05" in text
    assert (doc.parent / figure).read_bytes() == (out / "figure.png").read_bytes()


def test_resume_counts_a_file_from_before_a_new_config_field(tiny_run, monkeypatch, tmp_path):
    import shutil

    out, _ = tiny_run
    copy = tmp_path / "old"
    shutil.copytree(out, copy)
    for f in (copy / "points").glob("*.json"):  # as written before `weighting` existed
        r = json.loads(f.read_text())
        del r["study_point"]["spec"]["config"]["gpi"]["weighting"]
        f.write_text(json.dumps(r))
    calls = []
    monkeypatch.setattr(study_mod, "evaluate", lambda *a, **k: calls.append(a))
    # the files' policy seeds (the resume test before may have rerun them with others)
    n = json.loads(next((copy / "points").glob("*.json")).read_text())["policy_seeds"]
    study = _tiny_study(policy_seeds=n)
    from gpi.tasks.pusht.studies import _canonical

    study = Study(**{**study.__dict__, "canonical": _canonical})
    run_study(study, copy, resume=True, progress=False, log=None, workers=1)
    assert calls == []
    # a file whose evaluation differs is run again
    f = copy / "points" / "sigma=0.json"
    r = json.loads(f.read_text())
    r["study_point"]["spec"]["config"]["gpi"]["k"] = 7
    f.write_text(json.dumps(r))
    with pytest.raises(TypeError):  # the stub returns None: it was called
        run_study(study, copy, resume=True, progress=False, log=None, workers=1)
    assert len(calls) == 1


def test_lambda_study_draws_two_heat_maps_with_the_degenerate_column_marked():
    lam = pusht_study("lambdas", preset="paper")
    assert lam.figure == "heatmap" and lam.mark_x[0] == 0.0
    assert lam.metrics == ("pc_success", "avg_max_reward")
    assert {(p.x, p.y) for p in lam.points} == {
        (a, b) for a in (0, 0.5, 1, 1.5, 2) for b in (0, 0.5, 1, 1.5, 1.9)
    }
    assert lam.base["preset"] == "paper"
