"""ALOHA's sub-stage rates (ACT's Table I): stage reached = the episode's largest step
reward at least the stage's value; derived the same way for runs and committed files."""

import json
from pathlib import Path

import pytest

from gpi.eval.results import summarise
from gpi.tasks.aloha.env import REWARD_STAGES, SUCCESS_REWARD, restage, stage_flags

RESULTS = Path(__file__).resolve().parents[1] / "results"


def test_stage_flags_follow_the_reward_thresholds():
    assert stage_flags("transfer-cube", 0) == {
        "success_touched": False,
        "success_lifted": False,
        "success_transferred": False,
    }
    assert stage_flags("transfer-cube", 3) == {
        "success_touched": True,
        "success_lifted": True,
        "success_transferred": False,
    }
    assert stage_flags("insertion", 2) == {
        "success_grasped": True,
        "success_contact": False,
        "success_inserted": False,
    }
    for task, stages in REWARD_STAGES.items():  # the last stage is success
        assert stages[-1][1] == SUCCESS_REWARD
        assert all(stage_flags(task, SUCCESS_REWARD).values())  # fmt: skip


@pytest.mark.parametrize("task", sorted(REWARD_STAGES))
def test_restage_gives_monotone_rates_ending_at_success_and_changes_nothing_else(task):
    rewards = [0, 1, 2, 3, 4, 4, 2, 1, 3, 0]
    per_episode = [{"seed": i, "max_reward": r / SUCCESS_REWARD, "success": r == 4}
                   for i, r in enumerate(rewards)]  # fmt: skip
    results = {"task": "aloha", "aloha_task": task, **summarise(per_episode),
               "per_episode": per_episode, "wall_s": 1.0}  # fmt: skip
    out = restage(results)
    names = [name for name, _ in REWARD_STAGES[task]]
    rates = [out[f"pc_success_{n}"] for n in names]
    assert rates == sorted(rates, reverse=True)
    assert rates[-1] == out["pc_success"]
    for name, value in REWARD_STAGES[task]:
        assert out[f"pc_success_{name}"] == 100.0 * sum(r >= value for r in rewards) / 10
    new = {f"pc_success_{n}{ci}" for n in names for ci in ("", "_ci95")}
    assert set(out) == set(results) | new
    assert all(out[k] == v for k, v in results.items() if k != "per_episode")
    assert restage(out) == out  # idempotent
    assert list(out)[-2:] == ["per_episode", "wall_s"]  # the file's order kept


@pytest.mark.parametrize(
    "path",
    sorted(RESULTS.glob("aloha_*_state_*.json")) + sorted(RESULTS.glob("aloha_*_pixels.json")),
    ids=lambda p: p.name,
)
def test_committed_aloha_rows_carry_their_stage_rates(path):
    results = json.loads(path.read_text())
    assert restage(results) == results  # `make aloha-stages` has run on it
