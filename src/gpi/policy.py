"""GPIPolicy: Algorithm 1 of the paper, as a pure function of the query and the demos.

For a query x:
  1. distances from x to every demo state under the metric;
  2. per demo, the nearest point κ and d(x | Γ_i) = min over *its* states (or,
     with `projection="curve"`, over the piecewise-linear curve through them);
  3. the K demos with the smallest d(x | Γ_i);
  4. local policies λ1(d)·u_κ + λ2(d)·a_κ (see `gpi.flows`);
  5. their sum weighted by w = softmax(−β d).

Everything that changes over time (noise, smoothing, suppression, horizon)
lives in `gpi.runtime`; `act`, `act_batch` and `explain` depend only on the
query and the fitted demos.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gpi.demos import DemoError, Demos, real_array
from gpi.flows import (
    COMPOSITIONS,
    WEIGHTINGS,
    Exponential,
    Schedule,
    as_schedule,
    compose,
    demo_weights,
    mode_weights,
    schedule_params,
)
from gpi.metrics import (
    Angle,
    Euclidean,
    Metric,
    Quaternion,
    StateMetric,
    as_state_metric,
)
from gpi.policy_file import load_policy, save_policy
from gpi.search import BACKENDS, Restriction, SearchIndex, Segments, make_index

__all__ = ["GPIPolicy", "NotFittedError", "Query"]

_PROJECTIONS = ("sample", "curve")
_PRECISIONS = ("float32", "float64")
_PARAMS = (
    "k", "beta", "lambda1", "lambda2", "metric", "actuated", "attraction_gain", "projection",
    "distance_unit", "stop_at_end", "stationary_tol", "backend", "precision", "check_stability",
    "weighting", "composition", "mode_agreement", "n_jobs",
)  # fmt: skip
# what the index, the demos' storage or the tangent table is built from (the rest is
# read per call)
_STRUCTURAL = {"metric", "attraction_gain", "projection", "distance_unit", "stationary_tol",
               "backend", "precision"}  # fmt: skip
# float32 keeps a coordinate when its rounding stays within this fraction of the
# coordinate's spread over the demos; else the demos are stored in float64
FLOAT32_TOLERANCE = 1e-6
_UNIT_TOLERANCE = 1e-3  # |‖q‖ − 1| accepted (and normalised away) for quaternions


def _schedule_max(schedule: Schedule) -> float:
    """The largest value a λ schedule takes (its range lies between near and far)."""
    if isinstance(schedule, Exponential):
        return max(schedule.near, schedule.far)
    return float(schedule(np.zeros(1))[0])


def _unit_quaternions(q: np.ndarray, what: str) -> np.ndarray:
    norm = np.sqrt(np.sum(np.asarray(q, np.float64) ** 2, axis=-1, keepdims=True))
    bad = np.abs(norm - 1.0) > _UNIT_TOLERANCE
    if np.any(bad):
        row = int(np.flatnonzero(bad.ravel())[0])
        raise ValueError(
            f"{what}: quaternions must be unit (|norm - 1| <= {_UNIT_TOLERANCE:g}); row {row} "
            f"has norm {float(norm.ravel()[row]):.6g}"
        )
    return q / norm


def _storage_dtype(precision: str, *arrays: np.ndarray) -> np.dtype:
    """float64 when asked, or when float32 cannot hold the data: a value beyond its
    range, or rounding beyond FLOAT32_TOLERANCE of a coordinate's spread (data
    far from the origin); else float32."""
    if precision == "float64":
        return np.dtype(np.float64)
    for a in arrays:
        a = np.asarray(a, np.float64)
        with np.errstate(over="ignore"):
            a32 = a.astype(np.float32)
        if not np.all(np.isfinite(a32)):
            return np.dtype(np.float64)
        spread = a.max(axis=0) - a.min(axis=0)
        scale = np.where(spread > 0, spread, np.maximum(np.abs(a).max(axis=0), 1.0))
        if np.any(np.abs(a32 - a).max(axis=0) > FLOAT32_TOLERANCE * scale):
            return np.dtype(np.float64)
    return np.dtype(np.float32)


class NotFittedError(ValueError):
    """The policy was used before `fit`."""


@dataclass
class Query:
    """What one batch of policy calls computed; rows are queries, columns the K demos.

    demo (B, K) int, index (B, K) float (within-episode, fractional on a
    segment), distance (B, K), weight (B, K), point (B, K, n) the nearest
    point on each demo, progression and attraction (B, K, m) with λ applied,
    action (B, m) = Σ_k weight·(progression + attraction).
    """

    demo: np.ndarray
    index: np.ndarray
    distance: np.ndarray
    weight: np.ndarray
    point: np.ndarray
    progression: np.ndarray
    attraction: np.ndarray
    action: np.ndarray


class GPIPolicy:
    """Geometry-aware Policy Imitation: a policy made of demos, with no training.

    Args:
        k: number of nearest *demonstrations* composed (clipped to the number of demos).
        beta: softmax temperature, in 1 / `distance_unit`.
        weighting: how the K demos' flows are weighted by their distances:
            "softmax" w = softmax(−β d) (the paper's text), or "inverse-distance"
            w ∝ 1/(d + ε) (the authors' released code; β is not used).
        composition: "average" (Σ_K w π_i, the paper's) or "mode": within the
            heaviest group of demos whose progressions agree (cosine >=
            `mode_agreement`), its weights renormalised (`gpi.flows.mode_weights`):
            demos that disagree are not averaged.
        mode_agreement: the cosine at which two demos' progressions agree.
        lambda1: progression weight: a number or a `gpi.flows.Schedule` of d.
        lambda2: attraction weight, the fraction of the gap to the curve closed per
            step (stable for 0 < λ2 < 2): a number or a Schedule of d.
        metric: a `gpi.metrics.Metric` (whole state, robot part) or `StateMetric`;
            default Euclidean over the whole state.
        actuated: which state coordinate each action coordinate drives (default:
            all, in order); a None entry: that action coordinate drives no observed
            coordinate and gets no attraction (see `gpi.demos.parse_actuated`).
        attraction_gain: per action coordinate, the factor that turns a pull in
            state units into action units (e.g. 1 / joint range when actions are
            normalised joint targets); None: 1 everywhere. 0 turns it off there.
        projection: "sample" — κ is the nearest demo state (Algorithm 1);
            "curve" — the exact nearest point on the piecewise-linear curve through
            the demo's states, with the tangent interpolated, which is what the
            convergence proof (appendix A) needs.
        distance_unit: "step" — distances for β and λ schedules are divided by
            the median distance between consecutive demo states under the metric,
            measured at `fit` (so β = 1 means weights change by a factor e per one
            demo step of distance difference); or a positive number used as is.
        stop_at_end: the progression at each demo's last state is zero (the demo
            ends there), so rollouts settle at its end.
        stationary_tol: where a demo stood still, its states cannot be told apart,
            and the one nearest a query is often the first of them, whose command
            (keep still, gripper open) is not what the demo did next. With
            stationary_tol > 0 (in `distance_unit`s), each run of consecutive states
            within that distance of the run's first state takes the command of the
            run's last state: the progression leaves the stretch the way the demo
            left it. 0 (default): the demo's own commands. A run stops before a
            demo's last state (whose progression is `stop_at_end`'s).
        backend: nearest-demo search, see `gpi.search`: "numpy" (reference),
            "brute" (compiled, needs numba), "blocks" (exact branch and bound on
            boxes of demo segments, compiled), "tree" (exact k-d tree), "ann"
            (approximate HNSW, needs hnswlib), "auto" (blocks when numba is there
            and the metric allows, else brute, else numpy).
        precision: "float32" (default) or "float64": how the one copy of the demo
            states and actions is stored (feature-major). Queries and all
            arithmetic are float64 either way; float32 halves the memory.
        n_jobs: threads `act_batch` and `query` search a batch on (the compiled
            "blocks" backend; -1: every core; `search` alone runs on one); the same
            answers for any number. 1 (default) where worker processes already share
            the cores.

    Fitted attributes end in `_`: `demos_`, `metric_`, `distance_unit_`.
    """

    def __init__(
        self,
        *,
        k: int = 3,
        beta: float = 1.0,
        lambda1: float | Schedule = 1.0,
        lambda2: float | Schedule = 0.5,
        metric: Metric | StateMetric | None = None,
        actuated: Sequence[int | None] | None = None,
        attraction_gain: Sequence[float] | np.ndarray | None = None,
        projection: str = "curve",
        distance_unit: str | float = "step",
        stop_at_end: bool = True,
        stationary_tol: float = 0.0,
        backend: str = "auto",
        precision: str = "float32",
        check_stability: bool = True,
        weighting: str = "softmax",
        composition: str = "average",
        mode_agreement: float = 0.5,
        n_jobs: int = 1,
    ):
        self.k = k
        self.beta = beta
        self.lambda1 = lambda1
        self.lambda2 = lambda2
        self.metric = metric
        self.actuated = actuated
        self.attraction_gain = attraction_gain
        self.projection = projection
        self.distance_unit = distance_unit
        self.stop_at_end = stop_at_end
        self.stationary_tol = stationary_tol
        self.backend = backend
        self.precision = precision
        self.check_stability = check_stability
        self.weighting = weighting
        self.composition = composition
        self.mode_agreement = mode_agreement
        self.n_jobs = n_jobs

    # -- parameters --------------------------------------------------------------------
    def _check_params(self) -> None:
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or self.k < 1:
            raise ValueError(f"k: expected an integer >= 1, got {self.k!r}")
        try:
            beta = float(self.beta)
        except (TypeError, ValueError):
            raise ValueError(f"beta: expected a number > 0, got {self.beta!r}") from None
        if not (np.isfinite(beta) and beta > 0):
            raise ValueError(f"beta: expected a finite number > 0, got {self.beta!r}")
        self._lambda1 = as_schedule(self.lambda1, "lambda1")
        self._lambda2 = as_schedule(self.lambda2, "lambda2")
        top = _schedule_max(self._lambda2)
        if self.check_stability and top >= 2.0:
            # x ← x + π(x) closes a fraction λ2 of the gap per step: |1 − λ2| < 1
            raise ValueError(
                f"lambda2: {self._lambda2!r} reaches {top:g}; with actions that displace the "
                "actuated state, x <- x + pi(x) is stable only for 0 <= lambda2 < 2. Pass "
                "check_stability=False if the actions are not displacements (forces, joint "
                "targets) or to opt out"
            )
        if self.weighting not in WEIGHTINGS:
            raise ValueError(
                f"weighting: expected one of {tuple(WEIGHTINGS)}, got {self.weighting!r}"
            )
        if self.composition not in COMPOSITIONS:
            raise ValueError(
                f"composition: expected one of {COMPOSITIONS}, got {self.composition!r}"
            )
        try:
            agree = float(self.mode_agreement)
        except (TypeError, ValueError):
            agree = float("nan")
        if not -1.0 <= agree <= 1.0:
            raise ValueError(
                f"mode_agreement: expected a cosine in [-1, 1], got {self.mode_agreement!r}"
            )
        if self.projection not in _PROJECTIONS:
            raise ValueError(f"projection: expected one of {_PROJECTIONS}, got {self.projection!r}")
        if self.distance_unit != "step":
            try:
                unit = float(self.distance_unit)
            except (TypeError, ValueError):
                unit = float("nan")
            if not (np.isfinite(unit) and unit > 0):
                raise ValueError(
                    f"distance_unit: expected 'step' or a number > 0, got {self.distance_unit!r}"
                )
        try:
            tol = float(self.stationary_tol)
        except (TypeError, ValueError):
            tol = float("nan")
        if not (np.isfinite(tol) and tol >= 0):
            raise ValueError(
                f"stationary_tol: expected a finite number >= 0, got {self.stationary_tol!r}"
            )
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        if self.precision not in _PRECISIONS:
            raise ValueError(f"precision: expected one of {_PRECISIONS}, got {self.precision!r}")
        j = self.n_jobs
        if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or not (j >= 1 or j == -1):
            raise ValueError(f"n_jobs: expected an integer >= 1, or -1 (every core), got {j!r}")
        if self.metric is not None and not isinstance(self.metric, (Metric, StateMetric)):
            raise ValueError(f"metric: expected a gpi Metric or StateMetric, got {self.metric!r}")
        if self.attraction_gain is not None:
            gain = np.asarray(self.attraction_gain, dtype=np.float64)
            if gain.ndim != 1 or gain.size == 0 or not np.all(np.isfinite(gain) & (gain >= 0)):
                raise ValueError(
                    "attraction_gain: expected None or a list of finite numbers >= 0, "
                    f"got {self.attraction_gain!r}"
                )

    def get_params(self, deep: bool = False) -> dict[str, Any]:
        """The constructor arguments as given: `GPIPolicy(**p.get_params())` is an
        unfitted copy (as scikit-learn's estimators)."""
        return {name: getattr(self, name) for name in _PARAMS}

    def set_params(self, **params) -> GPIPolicy:
        """Change parameters; on a fitted policy they take effect at once, the same way
        on every backend: k, β, λ1, λ2, weighting, composition and stop_at_end at the
        next call; the metric, projection, backend, gains and distance unit rebuild the
        index from the fitted demos. `actuated` shapes the demos' actions: refit instead.
        precision="float32" rebuilds from the fitted demos too; "float64" does only
        where they are stored in float64 (`precision_`): a float32 copy is the only
        one kept, so the float64 values are gone and `fit` must be called again.
        A refused change leaves every parameter as it was."""
        unknown = sorted(set(params) - set(_PARAMS))
        if unknown:
            raise ValueError(f"set_params: unknown parameter(s) {unknown}; known: {list(_PARAMS)}")
        fitted = getattr(self, "demos_", None) is not None
        if fitted and "actuated" in params and params["actuated"] != self.actuated:
            raise ValueError("actuated: the fitted demos' actions depend on it; call fit again")
        if fitted and params.get("precision") == "float64" and self.precision_ == "float32":
            # a refit from the float32 copy would be float32 values in float64 storage,
            # not the float64 fit the parameter asks for
            raise ValueError(
                "precision: the fitted demos are stored in float32 (their float64 values "
                "are not kept); call fit again with precision='float64'"
            )
        old = self.get_params()
        for name, value in params.items():
            setattr(self, name, value)
        try:
            self._check_params()
            if fitted and "metric" in params:
                self._check_same_geometry()
        except ValueError:
            for name, value in old.items():
                setattr(self, name, value)
            raise
        if fitted:
            if set(params) & _STRUCTURAL:
                # the stored demos are prepared for this geometry already (checked above):
                # preparing them again would move their last bits
                self._fit_demos(self.demos_, prepared=True)
            self._flow_cache = None
        return self

    def _check_same_geometry(self) -> None:
        """A new metric on a fitted policy must prepare the demos as the fitted one did:
        fit normalises the states of quaternion terms and wraps the derived tangents
        of angle terms, and keeps only the prepared (and stored) copy, so a metric that
        prepares them otherwise cannot be a fresh fit without the original demos."""
        new = as_state_metric(
            self.metric if self.metric is not None else Euclidean(), self.demos_.state_dim
        )
        if _geometry_key(new, self.demos_) != _geometry_key(self.metric_, self.demos_):
            raise ValueError(
                "metric: the new metric prepares the demos differently at fit (quaternion "
                "terms normalise their states, angle terms wrap derived tangents), and "
                "only the prepared copy is kept; call fit again with it"
            )

    def get_config(self) -> dict[str, Any]:
        """The constructor arguments as JSON-ready values (metric and schedules as dicts)."""
        self._check_params()
        metric = self.metric.to_dict() if self.metric is not None else None
        actuated = self.actuated
        if isinstance(actuated, slice):
            actuated = None if self.demos_ is None else self.demos_.actuated.tolist()
        elif actuated is not None:
            actuated = [None if i is None else int(i) for i in list(np.atleast_1d(actuated))]
        gain = self.attraction_gain
        return {
            "k": int(self.k),
            "beta": float(self.beta),
            "lambda1": self._lambda1.to_dict(),
            "lambda2": self._lambda2.to_dict(),
            "metric": metric,
            "actuated": actuated,
            "attraction_gain": None if gain is None else [float(g) for g in gain],
            "projection": self.projection,
            "distance_unit": self.distance_unit,
            "stop_at_end": bool(self.stop_at_end),
            "stationary_tol": float(self.stationary_tol),
            "backend": self.backend,
            "precision": self.precision,
            "check_stability": bool(self.check_stability),
            "weighting": self.weighting,
            "composition": self.composition,
            "mode_agreement": float(self.mode_agreement),
            "n_jobs": int(self.n_jobs),
        }

    def __repr__(self) -> str:
        # the parameters as given, unchecked (as scikit-learn): repr must work on
        # the invalid ones that fit will refuse
        return (
            f"GPIPolicy(k={self.k!r}, beta={self.beta!r}, lambda1={self.lambda1!r}, "
            f"lambda2={self.lambda2!r}, projection={self.projection!r}, "
            f"metric={self.metric!r})"
        )

    demos_: Demos | None = None

    # -- fitting -----------------------------------------------------------------------
    def fit(self, states, actions=None) -> GPIPolicy:
        """Keep the demonstrations: `states` a list of (T_i, n) arrays (or a `Demos`).

        `actions` (list of (T_i, m), velocity per sample step in the actuated
        coordinates) are optional: without them the tangents are forward
        differences of the actuated coordinates.
        """
        self._check_params()
        return self._fit_demos(self._as_demos(states, actions))

    def _fit_demos(self, demos: Demos, prepared: bool = False) -> GPIPolicy:
        """Fit on `demos`; `prepared`: they went through `_checked_geometry` for a metric
        of the same geometry key already (a refit from the stored demos)."""
        self.metric_ = as_state_metric(
            self.metric if self.metric is not None else Euclidean(), demos.state_dim
        )
        self.demos_ = self._checked_geometry(demos, prepared)
        self._index_demos()
        if self.distance_unit == "step":
            # the median distance between consecutive demo states, under the metric
            # itself (a cosine term has no segment lengths for pruning, but has steps)
            valid = Segments.validity(self.demos_)
            held = self.index_.segments
            if held is not None and self.metric_.geodesic:  # measured by the index already
                steps = held.length[valid]
            else:
                S = self.demos_.states.astype(np.float64)
                steps = self.metric_.distance(S[:-1], S[1:])[valid]
            steps = steps[np.isfinite(steps) & (steps > 0)]
            self.distance_unit_ = float(np.median(steps)) if steps.size else 1.0
        else:
            self.distance_unit_ = float(self.distance_unit)
        self._tabulate_tangents()
        return self

    def _tabulate_tangents(self) -> None:
        """`tangent_actions_`: the command the progression uses at every demo state
        (the demos' own, or the stationary runs' leaving command, see `stationary_tol`)."""
        d = self.demos_
        self.tangent_actions_ = d.actions
        tol = float(self.stationary_tol) * self.distance_unit_
        if tol > 0:
            run_end = stationary_run_ends(d.states, d.starts, d.ends, self.metric_, tol)
            self.tangent_actions_ = np.ascontiguousarray(d.actions[run_end])
        self._flow_cache = None

    _quaternions: tuple = ()

    def _checked_geometry(self, d: Demos, prepared: bool = False) -> Demos:
        """Unit quaternions (normalised within a tolerance, else an error) and derived
        tangents that wrap on angle coordinates (`prepared`: done already)."""
        S, A = d.states, d.actions
        self._quaternions = tuple(
            idx for t, idx in zip(self.metric_.terms, self.metric_._idx)
            if isinstance(t.metric, Quaternion)
        )  # fmt: skip
        if prepared:
            return d
        for t, idx in zip(self.metric_.terms, self.metric_._idx):
            if isinstance(t.metric, Quaternion):
                S = S.astype(np.float64, copy=True) if S is d.states else S
                S[:, idx] = _unit_quaternions(S[:, idx], f"demo states, term {t.name!r}")
            if isinstance(t.metric, Angle) and d.derived_actions:
                # a forward difference across ±π is a small step, not ≈ 2π
                period = t.metric.period
                for i, f in enumerate(d.actuated):
                    if f in set(int(j) for j in idx):
                        A = A.astype(np.float64, copy=True) if A is d.actions else A
                        A[:, i] = np.mod(A[:, i] + 0.5 * period, period) - 0.5 * period
        return d if (S is d.states and A is d.actions) else replace(d, states=S, actions=A)

    def add(self, states, actions=None) -> GPIPolicy:
        """Append demonstrations without refitting the rest.

        The distance unit measured at `fit` is kept, so actions at queries
        whose K nearest demos are unchanged stay exactly the same.
        """
        self.check_fitted()
        new = self._as_demos(states, actions)
        if new.derived_actions != self.demos_.derived_actions:
            have = "derived tangents" if self.demos_.derived_actions else "given actions"
            raise DemoError(
                f"actions: the fitted demos use {have}; new demos must do the same "
                "(mixing them would mix action units)"
            )
        self.demos_ = self.demos_.concat(self._checked_geometry(new))
        self._index_demos()
        self._tabulate_tangents()
        return self

    def _as_demos(self, states, actions) -> Demos:
        if isinstance(states, Demos):
            if actions is not None:
                raise ValueError("actions: pass them inside the Demos object, not beside it")
            return states
        return Demos.from_episodes(states, actions, actuated=self.actuated)

    def _index_demos(self) -> None:
        """One copy of the demo states, feature-major in `precision`, and the index."""
        d = self.demos_
        dtype = _storage_dtype(self.precision, d.states, d.actions)
        self.precision_ = dtype.name
        self._features = np.ascontiguousarray(d.states.T, dtype=dtype)  # (n, N)
        # demos_.states is a view of that copy (row-major indexing, no second copy)
        self.demos_ = d = replace(
            d, states=self._features.T, actions=np.ascontiguousarray(d.actions, dtype=dtype)
        )
        self.attraction_gain_ = self._gain(d)
        # k beyond the demos composes them all (`k_`): said once here
        if self.k > d.n_episodes and (self.k, d.n_episodes) != getattr(self, "_k_said", None):
            self._k_said = (self.k, d.n_episodes)
            warnings.warn(f"k: {self.k} is more than the {d.n_episodes} demos; all "
                          f"{d.n_episodes} are composed", UserWarning, stacklevel=3)  # fmt: skip
        self.index_: SearchIndex = make_index(
            self.backend, self.metric_, d, self._features, self.projection,
            d.actuated, self.attraction_gain_,
        )  # fmt: skip
        self.backend_ = self.index_.name
        self._n = d.state_dim
        self._flow_cache = None

    @property
    def k_(self) -> int:
        """The demos composed per query: k, or every demo where k is more (no search,
        buffer or exclusion list is sized by the k asked for: k=10**5 made each act
        take 23 s). Follows `set_params(k=…)` after a fit."""
        return min(int(self.k), self.demos_.n_episodes)

    def _gain(self, d: Demos) -> np.ndarray:
        """(m,) pull-to-action factors: the given gains, 0 where nothing is observed."""
        m = d.action_dim
        if self.attraction_gain is None:
            gain = np.ones(m)
        else:
            gain = np.asarray(self.attraction_gain, dtype=np.float64)
            if gain.shape != (m,):
                raise ValueError(f"attraction_gain: {gain.size} values for {m} action coordinates")
        return np.where(d.observed, gain, 0.0)

    def _is_last(self, j: np.ndarray) -> np.ndarray:
        """True where flat index j is the last state of its demo."""
        ends = self.demos_.ends
        return ends[np.minimum(np.searchsorted(ends, j, side="right"), ends.size - 1)] - 1 == j

    def _tables(self) -> Segments:
        # the exhaustive indexes hold them; for the others they are made when asked
        # (not kept: "blocks" acts without them)
        held = self.index_.segments
        return held if held is not None else Segments(self.metric_, self.demos_)

    @property
    def episode_of_(self) -> np.ndarray:
        """(N,) the demo of every flat state."""
        return self._tables().episode_of

    @property
    def segment_valid_(self) -> np.ndarray:
        """(N − 1,) True where states j and j + 1 are in the same demo."""
        return self._tables().valid

    @property
    def segment_length_(self) -> np.ndarray:
        """(N − 1,) metric length of each segment, inf between demos."""
        return self._tables().length

    @property
    def tangents_(self) -> np.ndarray:
        """(N, m) the progression's tangent at every state: the demo actions, zero
        at each demo's last state when `stop_at_end`."""
        t = self.tangent_actions_.astype(np.float64)
        if self.stop_at_end:
            t[self.demos_.ends - 1] = 0.0
        return t

    def check_fitted(self) -> None:
        """Raise NotFittedError unless `fit` (or `load`) has run."""
        if getattr(self, "demos_", None) is None or not hasattr(self, "index_"):
            raise NotFittedError("policy: not fitted; call fit(states, actions) first")

    def validate_queries(self, X, name: str = "X") -> np.ndarray:
        """X as a float64 (B, n) array, or a ValueError naming `name` and the problem.
        Quaternion coordinates are left as given: the query normalises them, once."""
        return self._check_queries(X, name, 2, unit=False)

    # -- queries -----------------------------------------------------------------------
    def _check_queries(self, X, name: str, ndim: int, unit: bool = True) -> np.ndarray:
        self.check_fitted()
        try:
            X = real_array(X, name)  # the one array check: it names what is wrong
        except TypeError:
            raise ValueError(f"{name}: expected a numeric array") from None
        n = self.demos_.state_dim
        want = f"({n},)" if ndim == 1 else f"(B, {n})"
        if X.ndim != ndim or X.shape[-1] != n:
            raise ValueError(f"{name}: expected shape {want}, got {X.shape}")
        if X.size <= 64:  # a few queries: a Python pass beats numpy's call overhead
            finite = all(map(math.isfinite, X.ravel().tolist()))
        else:
            finite = bool(np.isfinite(X.sum())) or bool(np.all(np.isfinite(X)))
        if not finite:
            raise ValueError(f"{name}: contains NaN or inf")
        return self._unit_queries(X, name) if unit else X

    def _unit_queries(self, X: np.ndarray, name: str = "X") -> np.ndarray:
        """X with its quaternion coordinates normalised (a copy; X itself when the metric
        has none): what a query takes, for X already checked (`validate_queries`)."""
        if not self._quaternions:
            return X
        X = X.copy()  # normalised here, the caller's array untouched
        for idx in self._quaternions:
            X[..., idx] = _unit_quaternions(X[..., idx], name)
        return X

    def act(self, x) -> np.ndarray:
        """The action at one state x (n,) → (m,), in the units of the demos' actions."""
        return self._actions(x, "x", 1)[0]

    def act_batch(self, X) -> np.ndarray:
        """Actions at B states (B, n) → (B, m); row b equals `act(X[b])`."""
        return self._actions(X, "X", 2)

    def _actions(self, X, name: str, ndim: int) -> np.ndarray:
        index = getattr(self, "index_", None)  # None before fit: said by _check_queries
        if index is not None and index.composes and self.composition == "average":
            # search and composition in one call
            try:
                rows = real_array(X, name)
            except (TypeError, ValueError):
                rows = None  # said by _check_queries
            if rows is not None and rows.ndim == ndim and rows.shape[-1] == self._n:
                if self._quaternions:  # normalised as the general path does (same bits)
                    rows = self._check_queries(rows, name, ndim)
                rows = rows if ndim == 2 else rows[None]
                try:
                    action = self.index_.act(rows, self.k_, self._flows, self._threads)
                except ValueError:  # NaN or inf: said below, naming the argument
                    action = None
                if action is not None:
                    return action
        X = self._check_queries(X, name, ndim)
        return self._query(X if ndim == 2 else X[None]).action

    @property
    def _threads(self) -> int:
        """`n_jobs` as a number of threads (-1: every core)."""
        return (os.cpu_count() or 1) if self.n_jobs == -1 else int(self.n_jobs)

    @property
    def _flows(self) -> tuple:
        """What the compiled composition takes beside the search's answer; cached,
        and cleared by fit and set_params (λ, β and stop_at_end may change after fit)."""
        if self._flow_cache is None:
            self._flow_cache = (
                self.tangent_actions_,
                bool(self.stop_at_end),
                self.distance_unit_,
                float(self.beta),
                WEIGHTINGS[self.weighting],
                schedule_params(self._lambda1),
                schedule_params(self._lambda2),
            )
        return self._flow_cache

    def explain(self, x) -> dict[str, np.ndarray]:
        """The terms `act(x)` summed: act(x) == Σ_k weight[k]·(progression[k] + attraction[k]).

        Keys: demo (K,), index (K,) float κ within each demo, distance (K,)
        d(x | Γ_i), weight (K,), progression (K, m), attraction (K, m),
        point (K, n) the nearest point on each demo, gradient (K, m)
        ∇_{x'} d_rob at x toward that point, action (m,).
        """
        x = self._check_queries(x, "x", 1)
        q = self._query(x[None])
        out = {name: getattr(q, name)[0] for name in Query.__dataclass_fields__}
        # the paper's unit-gradient attraction direction (for a unit-weight Euclidean
        # d_rob, attraction = −λ2·d·gradient); only explanations need it
        grad = self.metric_.robot_gradient(x[None, :], q.point[0])
        d = self.demos_
        out["gradient"] = np.where(d.observed, grad[..., np.maximum(d.actuated, 0)], 0.0)
        return out

    def query(
        self,
        X: np.ndarray,
        state_mask: np.ndarray | None = None,
        *,
        demo_mask: np.ndarray | None = None,
        exclude: np.ndarray | None = None,
    ) -> Query:
        """The full computation for B queries (B, n).

        Which demo states a query may use (all by default): `state_mask` (B, N)
        bool, True where allowed; `demo_mask` (B, E) bool, True for allowed
        demos; `exclude` (B, L) int, flat state indices left out (−1: none).
        Row b composes min(k, demos allowed in row b) demos; slots past that
        (when rows differ) hold demo −1 and weight 0.
        """
        return self._query(self._check_queries(X, "X", 2), state_mask, demo_mask, exclude)

    def _query(self, X, state_mask=None, demo_mask=None, exclude=None) -> Query:
        """`query` on queries already checked."""
        r = Restriction.checked(X.shape[0], self.demos_, state_mask, demo_mask, exclude)
        return self._query_within(X, r)

    def _query_within(self, X, r: Restriction | None) -> Query:
        """`query` on queries already checked, under a restriction already checked (None:
        every state; the runtime's, which builds its own, skips a second check)."""
        if not self.index_.composes:
            return self._compose(X, *self.index_.search(X, self.k_, r))
        # the search and its composition in one compiled call
        demo, flat, dist, composed = self.index_.query(X, self.k_, r, self._flows,
                                                       self._threads)  # fmt: skip
        return self._compose(X, demo, flat, dist, composed)

    def search(
        self,
        X: np.ndarray,
        state_mask: np.ndarray | None = None,
        *,
        demo_mask: np.ndarray | None = None,
        exclude: np.ndarray | None = None,
    ):
        """The nearest-demo search alone: (demo (B, K), flat fractional index, distance).

        Per row the min(k, allowed) best demos, their nearest points (flat
        index into the concatenated states) and d(x | Γ); −1 / NaN / inf in
        slots past a row's count. Masks as `query`.
        """
        X = self._check_queries(X, "X", 2)
        return self._search(X, state_mask, demo_mask, exclude)

    def _search(self, X, state_mask, demo_mask, exclude):
        r = Restriction.checked(X.shape[0], self.demos_, state_mask, demo_mask, exclude)
        return self.index_.search(X, self.k_, r)

    # -- flows -------------------------------------------------------------------------
    def _compose(self, X, demo, flat, dist, composed=None) -> Query:
        """The Query of a search's answer; `composed`: the compiled composition of it
        (`SearchIndex.query`), else computed here."""
        d = self.demos_
        full = demo.size == 0 or demo.min() >= 0
        # slots past a row's count (fewer demos allowed than k) hold demo −1
        empty = None if full else demo < 0
        index = (
            flat - d.starts[demo]
            if full
            else np.where(empty, np.nan, flat - d.starts[np.maximum(demo, 0)])
        )
        if self.index_.composes:  # compiled twin of the lines below
            if composed is None:
                composed = self.index_.compose(X, demo, flat, dist, self._flows)
            weight, point, progression, attraction, action = composed
            if self.composition == "mode":  # on the kernel's weights
                weight, action = self.composed(dist, progression, attraction, weight)
            return Query(demo, index, dist, weight, point, progression, attraction, action)
        point, progression, attraction = self.flows(
            X, flat if full else np.where(empty, 0.0, flat), dist
        )
        if not full:
            point[empty] = np.nan
            progression[empty] = 0.0
            attraction[empty] = 0.0
        weight, action = self.composed(dist, progression, attraction)
        return Query(demo, index, dist, weight, point, progression, attraction, action)

    def composed(self, distance, progression, attraction,
                 weight=None) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """(weights (B, K), action (B, m)) of the K demos' flows at their distances
        d(x | Γ) (+inf: an empty slot, weight 0): `weighting` over d in distance units
        (or `weight`, already computed), then the composition: as they are ("average"),
        or the heaviest mode's ("mode", `gpi.flows.mode_weights`)."""
        if weight is None:
            weight = demo_weights(distance / self.distance_unit_, float(self.beta),
                                  self.weighting)  # fmt: skip
        if self.composition == "mode":
            weight = mode_weights(weight, progression, float(self.mode_agreement))
        return weight, compose(weight, progression + attraction)

    def flows(self, X: np.ndarray, flat: np.ndarray, dist: np.ndarray | None = None):
        """Local flows at queries X (B, n) for demo points at flat indices (B, K).

        `flat` indexes the concatenated demo states and may be fractional (a
        point on a segment). `dist` is d(x | Γ) for the λ schedules; None
        measures it to those points. Returns the demo points (B, K, n), the
        progression λ1(d)·u and the attraction λ2(d)·pull (B, K, m).
        """
        d = self.demos_
        j0 = np.floor(flat).astype(np.int64)
        s = flat - j0
        j1 = np.where(s > 0, np.minimum(j0 + 1, d.n_states - 1), j0)
        point = self.metric_.interpolate(
            d.states[j0].astype(np.float64), d.states[j1].astype(np.float64), s
        )
        if dist is None:
            dist = self.metric_.distance(X[:, None, :], point)
        T = self.tangent_actions_
        t0, t1 = T[j0].astype(np.float64), T[j1].astype(np.float64)
        if self.stop_at_end:  # the demo ends there: no progression
            t0[self._is_last(j0)] = 0.0
            t1[self._is_last(j1)] = 0.0
        tangent = (1.0 - s)[..., None] * t0 + s[..., None] * t1
        pull = self.metric_.pull(X[:, None, :], point)[..., np.maximum(d.actuated, 0)]
        pull = pull * self.attraction_gain_  # action units; 0 where nothing is observed
        du = dist / self.distance_unit_
        progression = self._lambda1(du)[..., None] * tangent
        attraction = self._lambda2(du)[..., None] * pull
        return point, progression, attraction

    # -- saving ------------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        """Bytes of every array the fitted policy keeps to act."""
        self.check_fitted()
        d = self.demos_
        arrays = (self._features, d.actions, d.starts, d.ends, d.actuated)  # states: a view
        table = 0 if self.tangent_actions_ is d.actions else self.tangent_actions_.nbytes
        return int(sum(a.nbytes for a in arrays)) + table + self.index_.nbytes

    def save(self, path: str | os.PathLike, metadata: dict | None = None) -> None:
        """Everything needed to act, as .npz arrays + a JSON header (no pickle;
        `gpi.policy_file`).

        `metadata` (JSON-serialisable) is stored beside it, e.g. a task adapter's
        configuration; `load` returns it as `policy.metadata_`.
        """
        save_policy(self, path, metadata)

    @classmethod
    def load(cls, path: str | os.PathLike) -> GPIPolicy:
        """A policy saved by `save`, acting exactly as it did (`gpi.policy_file`).

        Every field is checked (shapes, index ranges, finiteness, consistency);
        a bad one raises ValueError naming the file and the field."""
        return load_policy(cls, path)


def _geometry_key(metric: StateMetric, demos: Demos) -> tuple:
    """What `_checked_geometry` does to `demos` under `metric`: the coordinates of each
    quaternion term (normalised) and the actuated angle coordinates whose derived
    tangents are wrapped."""
    pairs = list(zip(metric.terms, metric._idx))
    quats = tuple(
        tuple(int(j) for j in idx) for t, idx in pairs if isinstance(t.metric, Quaternion)
    )
    angles: tuple = ()
    if demos.derived_actions:
        coords = {int(j) for t, idx in pairs if isinstance(t.metric, Angle) for j in idx}
        angles = tuple(i for i, f in enumerate(demos.actuated) if int(f) in coords)
    return quats, angles


def stationary_run_ends(states, starts, ends, metric, tol: float) -> np.ndarray:
    """(N,) for every flat demo state j, the last state of its stationary run: the run
    starts at a state r0 and takes the following states of the same demo while they
    stay within `tol` of r0 (under `metric`), stopping before the demo's last state.
    States in no run map to themselves."""
    S = np.asarray(states, np.float64)
    out = np.arange(S.shape[0], dtype=np.int64)
    for a, b in zip(np.asarray(starts).tolist(), np.asarray(ends).tolist()):
        if b - a < 3:
            continue
        # runs can only start where the next step is short: the loop visits those alone
        step = metric.distance(S[a : b - 2], S[a + 1 : b - 1])
        j = a
        while j < b - 2:
            if step[j - a] > tol:
                j += 1
                continue
            r = j + 1
            while r + 1 < b - 1 and float(metric.distance(S[j], S[r + 1])) <= tol:
                r += 1
            out[j : r + 1] = r
            j = r + 1
    return out
