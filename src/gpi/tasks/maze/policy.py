"""GPI on the maze: the suffix planner (the paper's selection cost over every demo state)
and the controllers that follow its plan, closed loop (`SuffixFollower`) or open loop
(`ReplayController`)."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from gpi.control import ControllerBase, GPIController, GPIParams
from gpi.data.types import DemoSet
from gpi.declared import DeclaredAdapter, Layout, declared_policy
from gpi.spec import TaskSpec, shipped_declaration

__all__ = [
    "MazeController",
    "ReplayController",
    "SuffixFollower",
    "SuffixPlanner",
    "SuffixWeights",
    "maze_declaration",
]


@dataclass(frozen=True)
class SuffixWeights:
    """The paper's selection cost
    D(i, k) = start·‖x0 − x_k‖ + goal·‖x_g − g_i‖ + length·(H_i − k)."""

    start: float = 10.0
    goal: float = 5.0
    # the paper's 0.1 per step made the last state of a demo ending at the start
    # (a zero-length suffix) cheaper than any real path here: PointMaze legs run
    # 80–250 steps of 0.01 s, so 0.1·(H − k) outweighed a goal term of a whole cell
    length: float = 0.01
    # a plan whose demo ends farther than this from the task goal is reported
    # as not reaching it (no demo suffix does)
    goal_tolerance: float = 0.5


class SuffixPlanner:
    """Choose (demo i, step k) minimising D(i, k) over every demo state, exactly.

    When some demos end within `goal_tolerance` of the task's goal, only they
    are candidates (`prefer_reaching`). Demos are indexed by goal and by the
    box around their positions: the goal
    term plus start·(distance from x0 to the box) bounds D from below for all
    of a demo's steps, so demos are visited in order of that bound, in
    batches, and the search stops when the next batch's bound exceeds the
    best D so far; each batch is one vectorised pass over its demos' states.
    """

    def __init__(
        self, weights: SuffixWeights | None = None, batch: int = 32, prefer_reaching: bool = True
    ):
        self.weights = weights or SuffixWeights()
        self.batch = int(batch)
        # minimise D over the demos whose goal is within goal_tolerance of the task's
        # when there are any (False: over all demos, the paper's selection as written)
        self.prefer_reaching = bool(prefer_reaching)

    def fit(self, demos: DemoSet) -> SuffixPlanner:
        """`demos`: maze legs (`maze_demos`: states [x, y, vx, vy], info["goals"])."""
        if not demos.observations:
            raise ValueError("demos: no demonstrations to plan from")
        self.demos_ = demos
        self.positions_ = np.concatenate([s[:, :2] for s in demos.observations])
        lengths = np.array([len(s) for s in demos.observations], dtype=np.int64)
        self.ends_ = np.cumsum(lengths)
        self.starts_ = self.ends_ - lengths
        self.step_ = np.concatenate([np.arange(n) for n in lengths])
        self.remaining_ = np.concatenate([n - 1 - np.arange(n) for n in lengths])  # H_i − k
        self.goals_ = np.asarray(demos.info["goals"], dtype=np.float64)
        self.box_lo_ = np.array([s[:, :2].min(axis=0) for s in demos.observations])
        self.box_hi_ = np.array([s[:, :2].max(axis=0) for s in demos.observations])
        return self

    def plan(self, start, goal) -> dict:
        """{demo, step, cost, horizon (steps of the suffix), visited demos}."""
        x0 = np.asarray(start, dtype=np.float64)[:2]
        xg = np.asarray(goal, dtype=np.float64)[:2]
        w = self.weights
        goal_dist = np.linalg.norm(self.goals_ - xg, axis=1)
        goal_term = w.goal * goal_dist
        # demos that end at the goal first: the paper's cost alone can prefer a
        # demo that ends near the start (a short suffix), then a line through walls
        cand = np.flatnonzero(goal_dist <= w.goal_tolerance) if self.prefer_reaching else None
        if cand is None or cand.size == 0:
            cand = np.arange(goal_dist.size)
        gap = np.maximum(np.maximum(self.box_lo_[cand] - x0, x0 - self.box_hi_[cand]), 0.0)
        bound = np.full(goal_dist.size, np.inf)
        bound[cand] = goal_term[cand] + w.start * np.linalg.norm(gap, axis=1)
        order = cand[np.argsort(bound[cand], kind="stable")]
        best = (np.inf, -1, -1)
        visited = 0
        for s in range(0, order.size, self.batch):
            ids = order[s : s + self.batch]
            if bound[ids[0]] >= best[0]:
                break
            lengths = self.ends_[ids] - self.starts_[ids]
            # the batch's state indices, without a Python loop: each demo's start,
            # repeated over its length, plus the position within it
            first = np.cumsum(lengths) - lengths
            idx = np.repeat(self.starts_[ids] - first, lengths) + np.arange(lengths.sum())
            owner = np.repeat(ids, lengths)
            D = (
                w.start * np.linalg.norm(self.positions_[idx] - x0, axis=1)
                + goal_term[owner]
                + w.length * self.remaining_[idx]
            )
            j = int(np.argmin(D))
            if D[j] < best[0]:
                best = (float(D[j]), int(owner[j]), int(self.step_[idx[j]]))
            visited += ids.size
        cost, demo, step = best
        horizon = len(self.demos_.observations[demo]) - step
        miss = float(np.linalg.norm(self.goals_[demo] - xg))
        return {
            "demo": demo,
            "step": step,
            "cost": cost,
            "horizon": horizon,
            "visited": visited,
            "goal_gap": miss,
            "reaches_goal": miss <= w.goal_tolerance,
        }

    def suffix(self, plan: dict, goal) -> np.ndarray:
        """The plan's positions (T, 2): the demo from its step to its end, then a
        straight last segment to the task's goal (the demo ends at its own goal)."""
        s = self.demos_.observations[plan["demo"]][plan["step"] :, :2]
        gap = np.asarray(goal, dtype=np.float64)[:2] - s[-1]
        n = max(1, int(np.ceil(np.linalg.norm(gap) / 0.05)))  # steps of ~ one demo step
        tail = s[-1] + gap * (np.arange(1, n + 1) / n)[:, None]
        return np.vstack([s, tail])


def maze_declaration() -> TaskSpec:
    """The follower's declaration (this package's spec.toml), read once."""
    return shipped_declaration("gpi.tasks.maze", "spec.toml")


class SuffixFollower(GPIController):
    """Follow a planned suffix closed loop with GPI's flow: the maze's declaration
    (`maze_declaration`) fitted on one curve, the plan.

    The plan (positions (T, 2)) is one demonstration curve (K = 1, exact curve
    projection): at a position x the flow gives the displacement
    u = λ1·(tangent at the nearest point κ) + λ2·(x_κ − x) per step; a push off the path
    is pulled back by the attraction term; the declared force action tracks u with a
    PD law on the observed velocity. `params`: GPI's parameters (None: the
    declaration's)."""

    def __init__(self, params: GPIParams | None = None):
        super().__init__()
        spec = maze_declaration()
        self.spec = spec if params is None else dataclasses.replace(spec, gpi=params)
        self.params = self.spec.gpi
        self.layout = Layout.indexed(self.spec)
        self.adapter = DeclaredAdapter(self.spec, self.layout)

    def start(self, plan_positions: np.ndarray) -> SuffixFollower:
        P = np.asarray(plan_positions, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] != 2 or len(P) < 2:
            raise ValueError(f"plan: expected (T >= 2, 2) positions, got {P.shape}")
        policy = declared_policy(self.spec, self.layout, self.adapter).fit([P])
        self.bind(policy, self.adapter, self.params.runtime)
        return self


class ReplayController(ControllerBase):
    """Open loop: a demo's recorded actions from the planned step on, then zeros."""

    def start(self, actions: np.ndarray) -> ReplayController:
        self.actions_ = np.asarray(actions, dtype=np.float64)
        self.reset()
        return self

    def reset(self, seed=None, env_ids=None) -> None:
        self.t_ = 0

    def act(self, observation: np.ndarray) -> np.ndarray:
        a = self.actions_[self.t_] if self.t_ < len(self.actions_) else np.zeros(2)
        self.t_ += 1
        return a


class MazeController(ControllerBase):
    """The maze's policy under the episode loop: at an episode's first observation
    [x, y, vx, vy, goal x, goal y] (`begin`), plan the demo suffix (`SuffixPlanner`,
    timed as plan_ms) and follow it, closed loop (`SuffixFollower`, follow "gpi") or
    by replaying the demo's recorded actions ("replay", open loop). The episode's seed
    (`reset`) reaches the follower it starts; `params`: the follower's GPI parameters
    (None: the maze declaration's)."""

    def __init__(self, planner: SuffixPlanner, follow: str = "gpi",
                 params: GPIParams | None = None):  # fmt: skip
        if follow not in ("gpi", "replay"):
            raise ValueError(f"follow: expected 'gpi' or 'replay', got {follow!r}")
        super().__init__()
        self.planner, self.follow, self.params = planner, follow, params
        self.plan_ = self.path_ = self.inner_ = None
        self._seed = None
        self._plan_ms: list[float] = []
        self._recording = False

    def reset(self, seed=None, env_ids=None) -> None:
        """The episode's seed, for the follower `begin` starts (one env)."""
        self._seed = seed

    def begin(self, env_id: int, obs) -> None:
        obs = np.asarray(obs, dtype=np.float64)
        x0, goal = obs[:4], obs[4:6]
        t = time.perf_counter()
        self.plan_ = self.planner.plan(x0, goal)
        self._plan_ms.append((time.perf_counter() - t) * 1e3)
        self.path_ = self.planner.suffix(self.plan_, goal)
        if self.follow == "gpi":
            self.inner_ = SuffixFollower(self.params).start(self.path_)
        else:
            actions = self.planner.demos_.actions[self.plan_["demo"]][self.plan_["step"] :]
            self.inner_ = ReplayController().start(actions)
        # the loop's seed for env 0 (one int per reset env: the stream it names)
        self.inner_.reset(seed=self._seed, env_ids=None if np.ndim(self._seed) == 0 else [0])
        self.inner_.record_steps(self._recording)

    def act(self, obs) -> np.ndarray:
        return self.inner_.act(np.asarray(obs, dtype=np.float64)[:4])

    def record_steps(self, on: bool) -> None:
        self._recording = bool(on)
        if self.inner_ is not None:
            self.inner_.record_steps(on)

    def step_record(self, env_id: int) -> dict | None:
        """The follower's record, its demo and κ named in the planner's demos: the
        suffix is demo `plan_demo` from step `plan_step` on (then a straight tail), and
        its curve starts there (`curve_start`)."""
        rec = None if self.inner_ is None else self.inner_.step_record(env_id)
        if rec is not None:
            used = rec["demo"] >= 0
            rec["demo"] = np.where(used, self.plan_["demo"], -1)
            rec["index"] = np.where(used, rec["index"] + self.plan_["step"], np.nan)
            rec["curve_start"] = float(self.plan_["step"])
        return rec

    def episode_info(self, env_id: int) -> dict:
        """The plan's fields, and its suffix positions (artifact `_path`)."""
        p = self.plan_
        return {"plan_demo": p["demo"], "plan_step": p["step"], "plan_horizon": p["horizon"],
                "plan_reaches_goal": p["reaches_goal"], "_path": self.path_}  # fmt: skip

    def timings(self) -> dict[str, list[float]]:
        out, self._plan_ms = {"plan_ms": self._plan_ms}, []
        return out

    @property
    def nbytes(self) -> int:
        d = self.planner.demos_
        return int(sum(s.nbytes + a.nbytes for s, a in zip(d.observations, d.actions)))

    def to_dict(self) -> dict:
        return {"name": "gpi" if self.follow == "gpi" else "replay", "follow": self.follow}
