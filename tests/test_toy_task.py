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
