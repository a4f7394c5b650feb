"""A new task costs a folder: the toy env and declaration in tests/toy_reach evaluate
(`gpi eval env:…`), write results and record (video, Rerun) through gpi unchanged."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

pytest.importorskip("gymnasium")

import toy_reach  # noqa: E402  (tests/ is on sys.path: registers toy_reach/Reach-v0)
from gpi.cli import main  # noqa: E402


@pytest.fixture(scope="module")
def toy_policy(tmp_path_factory):
    from gpi.data.lerobot import write_lerobot

    folder = tmp_path_factory.mktemp("toy")
    rng = np.random.default_rng(0)
    eps = [toy_reach.expert_episode(rng) for _ in range(40)]
    features = {k: {"dtype": "float32", "shape": [v], "names": None}
                for k, v in (("observation.state", 4), ("action", 2))}  # fmt: skip
    write_lerobot(folder / "data", eps, features, fps=10)
    out = folder / "policy.npz"
    argv = ["fit", "--data", str(folder / "data"), "--spec", str(toy_reach.SPEC), "--out", str(out)]
    assert main(argv) == 0
    return out


def test_the_toy_task_evaluates_in_the_object_frame(toy_policy, tmp_path):
    out = tmp_path / "r.json"
    argv = ["eval", "env:toy_reach/Reach-v0", "--policy-file", str(toy_policy), "--seeds",
            "0:20", "--workers", "1", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    r = json.loads(out.read_text())
    assert r["task"] == "env:toy_reach/Reach-v0" and r["n_episodes"] == 20
    # the demos' straight approach, carried to each episode's goal
    assert r["pc_success"] >= 90, r["pc_success"]
    assert r["policy"]["spec"]["frame"] == {"kind": "object", "object": "goal", "robot": "agent"}
    # and reports: `gpi report` gives declared tasks their section
    md = tmp_path / "results.md"
    assert main(["report", str(out), "--out", str(md)]) == 0
    row = [line for line in md.read_text().splitlines() if line.startswith("| toy_reach/")]
    assert len(row) == 1 and "| toy-reach | object (goal) | 40 | custom | 20 |" in row[0]


def test_the_toy_task_in_the_world_frame_does_worse(toy_policy, tmp_path):
    """The frame is what carries 40 demos to goals they never saw."""
    import gpi

    _, spec, _ = gpi.declared.load_declared(toy_policy)
    world = spec.replace(frame={"kind": "world"})
    world.save(tmp_path / "world.toml")
    data = gpi.GPIPolicy.load(toy_policy).metadata_["source"]["data"]
    assert main(["fit", "--data", data, "--spec", str(tmp_path / "world.toml"), "--out",
                 str(tmp_path / "w.npz")]) == 0  # fmt: skip
    out = tmp_path / "w.json"
    argv = ["eval", "env:toy_reach/Reach-v0", "--policy-file", str(tmp_path / "w.npz"),
            "--seeds", "0:20", "--workers", "1", "--out", str(out), "--quiet"]  # fmt: skip
    assert main(argv) == 0
    assert json.loads(out.read_text())["pc_success"] <= 60


def test_the_toy_task_records_videos_and_rerun(toy_policy, tmp_path):
    argv = ["eval", "env:toy_reach/Reach-v0", "--policy-file", str(toy_policy), "--seeds", "0:2",
            "--workers", "1", "--video", str(tmp_path / "v"), "--quiet"]  # fmt: skip
    if importlib.util.find_spec("rerun") is not None:
        argv += ["--viz", str(tmp_path / "rr"), "--viz-episodes", "1"]
    assert main(argv) == 0
    assert sorted(p.name for p in (tmp_path / "v").iterdir())[0].startswith("env_seed0_policy0_")
    if importlib.util.find_spec("rerun") is not None:
        (rec,) = list((tmp_path / "rr").iterdir())
        assert rec.suffix == ".rrd" and rec.stat().st_size > 0


def test_validate_prefers_the_frame_that_generalises(toy_policy, tmp_path):
    """`gpi validate`: held-out demos replayed open loop; the object frame imitates
    them better than the world frame (it is what makes the closed loop succeed)."""
    import gpi
    from gpi.validate import heldout_split, validate_declared

    assert heldout_split(10, 5) == ([1, 2, 3, 4, 6, 7, 8, 9], [0, 5])
    with pytest.raises(ValueError, match="every: expected >= 2"):
        heldout_split(10, 1)
    _, spec, _ = gpi.declared.load_declared(toy_policy)
    data = gpi.GPIPolicy.load(toy_policy).metadata_["source"]["data"]
    obj = validate_declared(data, spec)
    world = validate_declared(data, spec.replace(frame={"kind": "world"}))
    assert obj["split"] == {"every": 5, "offset": 0, "n_fit": 32, "n_heldout": 8}
    assert obj["action_error_mean"] < 0.5 * world["action_error_mean"]
    out = tmp_path / "v.json"
    assert main(["validate", "--data", data, "--spec", str(toy_reach.SPEC), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["n_heldout_steps"] == obj["n_heldout_steps"]


def test_tune_keeps_the_best_candidate_and_writes_a_declaration(toy_policy, tmp_path):
    """`gpi tune`'s sweep on the toy task: every run recorded, the chosen declaration the
    best-scoring one, written as TOML that `gpi fit --spec` takes; `gpi validate --rank`
    scores the record's candidates and correlates them with their success."""
    import gpi
    from gpi.eval.declared_tune import tune_declared
    from gpi.eval.sweep import score
    from gpi.spec import TaskSpec

    _, spec, _ = gpi.declared.load_declared(toy_policy)
    data = gpi.GPIPolicy.load(toy_policy).metadata_["source"]["data"]
    axes = [("frame", [{"frame": spec.frame.to_dict()}, {"frame": "world"}]),
            ("lambda2", [{"lambda2": 0.05}, {"lambda2": 0.25}])]  # fmt: skip
    out = tmp_path / "tuned.toml"
    tuned = tune_declared(data, spec, "toy_reach/Reach-v0", out, seeds=(0, 12), axes=axes,
                          workers=1, log=lambda *_: None)  # fmt: skip
    record = json.loads((tmp_path / "tuned.sweep.json").read_text())
    assert len(record["runs"]) == 4 and (tmp_path / "tuned.sweep.md").is_file()
    best = max(record["runs"][2:], key=score)
    assert TaskSpec.from_toml(out) == tuned == TaskSpec.from_dict(best["config"])
    assert tuned.frame.kind == "object"
    rank = tmp_path / "rank.json"
    assert main(["validate", "--data", data, "--rank", str(tmp_path / "tuned.sweep.json"),
                 "--out", str(rank)]) == 0  # fmt: skip
    r = json.loads(rank.read_text())
    assert r["n_candidates"] == 4 and -1 <= r["spearman_rho_success"] <= 1
