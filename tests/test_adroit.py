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

from gpi.tasks.adroit import AdroitDemos, generate_adroit_demos  # noqa: E402


def test_the_door_expert_makes_successful_demonstrations(tmp_path):
    demos = generate_adroit_demos("door", 3, seed=0, noise="mean", progress=False)
    assert len(demos.observations) == 3 and demos.success.all()
    assert demos.observations[0].shape == (200, 39) and demos.actions[0].shape == (200, 28)
    demos.save(tmp_path / "door.npz")
    again = AdroitDemos.load(tmp_path / "door.npz")
    assert again.task == "door" and again.n_steps == demos.n_steps
    np.testing.assert_array_equal(again.actions[2], demos.actions[2])
    assert again.meta["noise"] == "mean"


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
    kept = AdroitDemos.load(out)
    assert len(kept.observations) == 4 and kept.meta["attempts"] == 4
    only = generate_adroit_demos("pen", 2, seed=0, progress=False)
    assert only.success.all() and len(only.observations) == 2


@pytest.mark.skipif(not (SHARED / "door_human_demos.npz").exists(), reason="needs ../shared")
def test_door_human_demonstrations_load():
    from gpi.tasks.adroit import load_door_human_demos

    demos = load_door_human_demos(SHARED / "door_human_demos.npz")
    assert len(demos.observations) == 25 and demos.n_steps == 6729
    assert all(o.shape[1] == 39 for o in demos.observations)
