"""The simulated handover (issue 18): GPI's phase synchronisation with a hand."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpi.cli import main
from gpi.examples.handover import (
    DEMO_STEPS,
    ROBOT_START,
    PhaseSync,
    hand_from_phase,
    random_hand_motion,
    replay_robot,
    run_handover,
    timing,
)


@pytest.fixture(scope="module")
def policy():
    return PhaseSync().fit()


def _profile(*segments: tuple[int, float], show: int = 5) -> np.ndarray:
    """True hand phases: `show` steps still, then (steps, rate) segments."""
    phase, k = [0.0] * show, 0.0
    for n, rate in segments:
        for _ in range(n):
            k = float(np.clip(k + rate, 0.0, DEMO_STEPS))
            phase.append(k)
    return np.asarray(phase)


def test_a_pause_of_the_hand_pauses_the_robot(policy):
    phase = _profile((50, 1.0), (40, 0.0), (80, 1.0))
    run = run_handover(policy, hand_from_phase(phase, np.ones(len(phase))))
    pause = slice(5 + 50 + 10, 5 + 90)  # the pause, once the robot has caught up
    steps = np.linalg.norm(np.diff(run["robot"][pause], axis=0), axis=1)
    assert steps.max() < 1e-3  # < 1 mm per step: held
    assert np.ptp(run["robot_phase"][pause]) < 0.1
    assert abs(run["robot_phase"][pause][0] - 50.0) < 1.0  # at the hand's phase
    # and it moves again when the hand does
    assert run["robot_phase"][-1] > DEMO_STEPS - 2


def test_a_reversal_never_moves_the_robot_past_the_hands_phase(policy):
    phase = _profile((70, 1.5), (40, -1.0), (30, 0.0), (80, 1.0))
    run = run_handover(policy, hand_from_phase(phase, np.ones(len(phase))))
    k_r = run["robot_phase"]
    assert np.all(k_r <= np.maximum.accumulate(phase) + 0.5)
    advanced = np.diff(k_r) > 0.05
    assert np.all(k_r[1:][advanced] <= phase[1:][advanced] + 0.5)
    top = int(np.argmax(phase[:80]))  # the reversal: the robot holds, it does not retreat
    back = slice(top + 3, top + 40)
    assert np.ptp(k_r[back]) < 0.5
    assert k_r[back].min() > phase[back].min() + 10  # ahead of the retreating hand, held


def test_no_fruit_no_motion(policy):
    """Below the detection gate the hand's phase is not trusted: the robot stays."""
    phase = _profile((100, 1.0))
    run = run_handover(policy, hand_from_phase(phase, np.full(len(phase), 0.1)))
    assert np.allclose(run["robot"], ROBOT_START, atol=1e-9)
    assert not run["gate"].any()


def test_phase_sync_hands_over_closer_in_time_than_the_time_indexed_replay(policy):
    rng = np.random.default_rng(3)
    gpi_err, rep_err = [], []
    while len(gpi_err) < 8:
        m = random_hand_motion(rng)
        g = timing(m, run_handover(policy, m)["robot"])
        if g["hand_reaches_s"] is None:  # this hand never got there: no handover to time
            assert g["robot_reaches_s"] is None
            continue
        gpi_err.append(g["timing_error_s"])
        rep_err.append(timing(m, replay_robot(m)["robot"])["timing_error_s"])
    assert None not in gpi_err
    assert np.mean(gpi_err) < 0.5 * np.mean(rep_err)


def test_cli_example_handover_writes_figures_and_metrics(tmp_path):
    assert main(["example", "handover", "--out", str(tmp_path), "--motions", "3"]) == 0
    for name in ("phases.png", "timing.png", "metrics.json"):
        assert (tmp_path / name).stat().st_size > 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["n_motions"] == 3 and len(m["motions"]) == 3
    assert m["gpi"]["handovers"] <= 3
    assert set(m["replay"]) >= {"timing_error_s_mean", "mean_abs_phase_lag_s"}
