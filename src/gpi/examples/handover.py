"""Phase synchronisation, simulated: the paper's human–robot fruit handover.

One demonstration pairs a hand trajectory with a robot trajectory, both sampled on
the same clock (index k, `DT` seconds apart): the hand brings the fruit to its
handover point while the planar point robot reaches for its own, and both arrive at
the demo's last index. At run time the hand moves along a similar path with other
speeds, pauses, reversals and sensing noise, and a detection score (a noisy
synthetic stand-in for the paper's CLIP score; CLIP weights cannot be downloaded
here) is low until the fruit is shown.

Two distance fields, both `GPIPolicy` searches over the one demo:
- the hand's, over [hand position, detection score] (the demo's score is 1): its
  nearest point gives the hand's phase κ_h, and its distance gates it — while the
  observed hand is far from the demonstrated path or the fruit is not detected, the
  phase does not advance (the paper combines the score with the deviation from the
  demonstrated hand trajectory);
- the robot's, over its position: the progression + attraction flow at its own
  nearest point κ_r.
The robot follows the progression until its phase reaches the hand's: the
progression is scaled by clip(κ_h − κ_r, 0, `max_rate`) (demo steps per step), so it
catches up at up to `max_rate` times the demo's speed, slows as it nears the hand's
phase, and holds (attraction only, back onto its path) when the hand pauses or
reverses: it never runs ahead of the hand.

Compared with a time-indexed replay of the robot's demo, started when the fruit is
first detected. Metrics: phase lag = κ_r − the hand's true phase, in seconds;
handover timing error = |time the robot reaches its handover point − time the hand
reaches its own|, over random hand motions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.io import write_json
from gpi.metrics import Euclidean, StateMetric, Term
from gpi.policy import GPIPolicy

__all__ = [
    "DT",
    "HandMotion",
    "PhaseSync",
    "handover_demo",
    "random_hand_motion",
    "replay_robot",
    "run_handover",
    "run_handover_example",
]

DT = 0.05  # s per step (20 Hz)
DEMO_STEPS = 120  # the demo's handover index (its last)
HAND_START, HAND_GOAL = np.array([-0.6, 0.8]), np.array([0.0, 0.35])
ROBOT_START, ROBOT_GOAL = np.array([0.6, -0.3]), np.array([0.05, 0.3])
REACHED = 0.01  # m: a point has reached its handover point
SCORE_GATE = 0.5  # the detection score (0..1) that counts as "fruit shown"
SCORE_WEIGHT = 0.5  # m per unit of missing score in the hand's distance field
PATH_GATE = 0.1  # m: the hand's distance field beyond which its phase is not trusted


def _min_jerk(s: np.ndarray) -> np.ndarray:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _curve(start: np.ndarray, goal: np.ndarray, bend: float, s: np.ndarray) -> np.ndarray:
    """A bent path from start to goal at path parameters s ∈ [0, 1] (geometry only)."""
    chord = goal - start
    normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
    return start + s[:, None] * chord + (bend * np.sin(np.pi * s))[:, None] * normal


def handover_demo() -> tuple[np.ndarray, np.ndarray]:
    """The one demonstration: hand (T, 2) and robot (T, 2) positions on one clock,
    T = DEMO_STEPS + 1, both reaching their handover points at the last index."""
    s = _min_jerk(np.linspace(0.0, 1.0, DEMO_STEPS + 1))
    return _curve(HAND_START, HAND_GOAL, 0.12, s), _curve(ROBOT_START, ROBOT_GOAL, -0.1, s)


@dataclass
class HandMotion:
    """One run-time hand motion: observed positions and scores per step, and the true
    phase (the demo index its motion is at) for scoring."""

    observed: np.ndarray  # (S, 2) with sensing noise
    score: np.ndarray  # (S,) detection score
    phase: np.ndarray  # (S,) true demo index, fractional

    @property
    def steps(self) -> int:
        return len(self.phase)


def hand_from_phase(
    phase: np.ndarray,
    score: np.ndarray,
    rng: np.random.Generator | None = None,
    noise: float = 0.0,
    offset: float = 0.0,
) -> HandMotion:
    """The hand at the given true phases (demo indices), its path bent sideways by up
    to `offset` m (a similar, not identical, path), with Gaussian sensing noise."""
    hand, _ = handover_demo()
    k = np.clip(phase, 0.0, DEMO_STEPS)
    pos = np.stack([np.interp(k, np.arange(DEMO_STEPS + 1), hand[:, i]) for i in (0, 1)], 1)
    if offset:
        chord = HAND_GOAL - HAND_START
        normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
        pos = pos + (offset * np.sin(np.pi * k / DEMO_STEPS))[:, None] * normal
    if noise:
        rng = rng or np.random.default_rng(0)
        pos = pos + rng.normal(0.0, noise, size=pos.shape)
    return HandMotion(observed=pos, score=np.asarray(score, float), phase=np.asarray(phase, float))


def random_hand_motion(rng: np.random.Generator, steps: int = 400) -> HandMotion:
    """A hand that waits (fruit not yet shown), then moves along the demo's path in
    segments of random speed (0.4–2× the demo's), pausing and reversing at random;
    1 cm sensing noise; a path bent by up to ±3 cm; a noisy detection score."""
    show = int(rng.integers(10, 40))  # steps before the fruit is shown
    phase = np.zeros(steps)
    k, t = 0.0, show
    while t < steps:
        kind = rng.choice(["move", "pause", "reverse"], p=[0.7, 0.15, 0.15])
        n = int(rng.integers(5, 25))
        if kind == "move":
            rate = rng.uniform(0.4, 2.0)
        elif kind == "pause":
            rate = 0.0
        else:
            rate = -rng.uniform(0.3, 1.0)
        for _ in range(n):
            if t >= steps:
                break
            k = float(np.clip(k + rate, 0.0, DEMO_STEPS))
            phase[t] = k
            t += 1
    score = np.where(np.arange(steps) < show, 0.1, 0.85) + rng.normal(0.0, 0.12, steps)
    return hand_from_phase(phase, np.clip(score, 0.0, 1.0), rng, noise=0.01,
                           offset=float(rng.uniform(-0.03, 0.03)))  # fmt: skip


class PhaseSync:
    """The robot's policy: GPI's flow on its own path, its progression gated by the
    hand's phase (module doc). `fit()` builds both fields from `handover_demo()`."""

    def __init__(self, lambda2: float = 0.5, max_rate: float = 2.0, smoothing: float = 0.5):
        self.lambda2 = lambda2
        self.max_rate = max_rate
        self.smoothing = smoothing  # EMA factor on the observed hand and its score

    def fit(self) -> PhaseSync:
        hand, robot = handover_demo()
        hand_state = np.column_stack([hand, np.ones(len(hand))])  # the demo shows the fruit
        metric = StateMetric(
            [Term("hand", (0, 1), Euclidean()),
             Term("score", (2,), Euclidean(), weight=SCORE_WEIGHT)], 3,
        )  # fmt: skip
        self.hand_field_ = GPIPolicy(k=1, metric=metric, projection="curve").fit([hand_state])
        self.robot_policy_ = GPIPolicy(k=1, lambda1=1.0, lambda2=self.lambda2,
                                       projection="curve").fit([robot])  # fmt: skip
        return self

    def reset(self) -> None:
        self._phase = 0.0  # the last trusted hand phase
        self._score = 0.0
        self._hand = None

    def hand_phase(self, hand: np.ndarray, score: float) -> tuple[float, bool]:
        """(κ_h, gate open): the hand's phase, held at its last trusted value while
        the field says the hand is off the path or the fruit is not detected."""
        a = self.smoothing
        self._score = a * self._score + (1 - a) * float(score)
        hand = np.asarray(hand, float)
        self._hand = hand if self._hand is None else a * self._hand + (1 - a) * hand
        x = np.array([[self._hand[0], self._hand[1], self._score]])
        q = self.hand_field_.query(x)
        open_ = self._score >= SCORE_GATE and float(q.distance[0, 0]) <= PATH_GATE + (
            SCORE_WEIGHT * (1.0 - SCORE_GATE)
        )
        if open_:
            self._phase = float(q.index[0, 0])
        return self._phase, open_

    def step(self, robot: np.ndarray, hand: np.ndarray, score: float) -> tuple[np.ndarray, dict]:
        """The robot's displacement for this step, and what it used."""
        k_h, open_ = self.hand_phase(hand, score)
        q = self.robot_policy_.query(np.asarray(robot, float)[None])
        k_r = float(q.index[0, 0])
        gain = float(np.clip(k_h - k_r, 0.0, self.max_rate))
        move = q.weight[0, 0] * (gain * q.progression[0, 0] + q.attraction[0, 0])
        return move, {"hand_phase": k_h, "robot_phase": k_r, "gate": open_, "gain": gain}


def run_handover(policy: PhaseSync, motion: HandMotion) -> dict[str, np.ndarray]:
    """One run: the robot under `policy` beside `motion`. Arrays per step: robot (S, 2),
    robot_phase, hand_phase (estimated), gate."""
    policy.reset()
    robot = ROBOT_START.astype(float).copy()
    out = {"robot": [], "robot_phase": [], "hand_phase": [], "gate": []}
    for t in range(motion.steps):
        move, info = policy.step(robot, motion.observed[t], motion.score[t])
        robot = robot + move
        out["robot"].append(robot.copy())
        out["hand_phase"].append(info["hand_phase"])
        out["gate"].append(info["gate"])
        out["robot_phase"].append(float(policy.robot_policy_.query(robot[None]).index[0, 0]))
    return {k: np.asarray(v) for k, v in out.items()}


def replay_robot(motion: HandMotion, smoothing: float = 0.5) -> dict[str, np.ndarray]:
    """The time-indexed replay: the robot's demo played at its recorded speed from the
    first step the (smoothed) score says the fruit is shown."""
    _, robot = handover_demo()
    ema, start = 0.0, None
    phase = np.zeros(motion.steps)
    for t in range(motion.steps):
        ema = smoothing * ema + (1 - smoothing) * motion.score[t]
        if start is None and ema >= SCORE_GATE:
            start = t
        phase[t] = 0.0 if start is None else min(t - start + 1, DEMO_STEPS)
    pos = np.stack([np.interp(phase, np.arange(DEMO_STEPS + 1), robot[:, i]) for i in (0, 1)], 1)
    return {"robot": pos, "robot_phase": phase}


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def timing(motion: HandMotion, robot: np.ndarray) -> dict:
    """When the hand and the robot first reach their handover points (s), and the
    timing error between the two (None unless both got there)."""
    t_hand = _first(motion.phase >= DEMO_STEPS - 1e-9)
    t_robot = _first(np.linalg.norm(robot - ROBOT_GOAL, axis=1) <= REACHED)
    err = None if t_hand is None or t_robot is None else abs(t_robot - t_hand) * DT
    return {"hand_reaches_s": None if t_hand is None else t_hand * DT,
            "robot_reaches_s": None if t_robot is None else t_robot * DT,
            "timing_error_s": err}  # fmt: skip


def _lag(motion: HandMotion, robot_phase: np.ndarray) -> np.ndarray:
    """κ_r − the hand's true phase, in seconds, per step."""
    return (robot_phase - motion.phase) * DT


def run_handover_example(out: str | Path, n_motions: int = 100, seed: int = 0) -> dict:
    """Write phases.png (one motion: both phases over time), timing.png (the timing
    errors over `n_motions` random motions, GPI and replay) and metrics.json."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    policy = PhaseSync().fit()
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n_motions):
        motion = random_hand_motion(rng)
        gpi_run, rep = run_handover(policy, motion), replay_robot(motion)
        g, r = timing(motion, gpi_run["robot"]), timing(motion, rep["robot"])
        ahead = float(np.max(gpi_run["robot_phase"] - np.maximum.accumulate(motion.phase)))
        lag_g = float(np.mean(np.abs(_lag(motion, gpi_run["robot_phase"]))))
        lag_r = float(np.mean(np.abs(_lag(motion, rep["robot_phase"]))))
        rows.append({
            "motion": i,
            "gpi": {**g, "mean_abs_lag_s": lag_g, "max_ahead_of_hand_s": ahead * DT},
            "replay": {**r, "mean_abs_lag_s": lag_r},
        })  # fmt: skip
        if i == 0:
            first = (motion, gpi_run, rep)

    def summary(name: str) -> dict:
        errs = np.array([row[name]["timing_error_s"] for row in rows
                         if row[name]["timing_error_s"] is not None])  # fmt: skip
        lags = np.array([row[name]["mean_abs_lag_s"] for row in rows])
        early = sum(row[name]["robot_reaches_s"] is not None and row[name]["hand_reaches_s"] is None
                    for row in rows)  # fmt: skip
        return {
            "handovers": int(errs.size),
            # the robot at its handover point in a motion whose hand never got there
            "robot_reached_without_hand": int(early),
            "timing_error_s_mean": float(errs.mean()) if errs.size else None,
            "timing_error_s_median": float(np.median(errs)) if errs.size else None,
            "timing_error_s_p90": float(np.quantile(errs, 0.9)) if errs.size else None,
            "mean_abs_phase_lag_s": float(lags.mean()),
        }

    metrics = {
        "example": "handover",
        "dt_s": DT,
        "demo_steps": DEMO_STEPS,
        "n_motions": n_motions,
        "seed": seed,
        "policy": {
            "lambda2": policy.lambda2,
            "max_rate": policy.max_rate,
            "score_gate": SCORE_GATE,
            "path_gate_m": PATH_GATE,
        },  # fmt: skip
        "gpi": summary("gpi"),
        "replay": summary("replay"),
        "max_ahead_of_hand_s": max(row["gpi"]["max_ahead_of_hand_s"] for row in rows),
        "motions": rows,
    }

    motion, gpi_run, rep = first
    t = np.arange(motion.steps) * DT
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, motion.phase * DT, color="k", label="hand (true phase)")
    ax.plot(t, gpi_run["hand_phase"] * DT, color="0.6", lw=1, label="hand phase, estimated")
    ax.plot(t, gpi_run["robot_phase"] * DT, color="tab:blue", label="robot, GPI phase sync")
    ax.plot(t, rep["robot_phase"] * DT, color="tab:orange", ls="--",
            label="robot, time-indexed replay")  # fmt: skip
    ax.set(xlabel="time (s)", ylabel="phase (s of the demo)", title="Handover: phases over time")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "phases.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, color in (("gpi", "tab:blue"), ("replay", "tab:orange")):
        errs = [row[name]["timing_error_s"] for row in rows
                if row[name]["timing_error_s"] is not None]  # fmt: skip
        ax.hist(errs, bins=20, alpha=0.6, color=color, label=f"{name} ({len(errs)} handovers)")
    ax.set(xlabel="handover timing error (s)", ylabel="motions",
           title=f"{n_motions} random hand motions")  # fmt: skip
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "timing.png", dpi=120)
    plt.close(fig)
    write_json(out / "metrics.json", metrics)
    return metrics
