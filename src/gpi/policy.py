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

import os
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from gpi.bounds import BlockIndex, block_act_kernel, block_rows_kernel, block_search_kernel
from gpi.demos import DemoError, Demos, actuated_to_list
from gpi.flows import Schedule, as_schedule, compose_kernel, schedule_params, softmax_weights
from gpi.io import read_npz, write_npz
from gpi.metrics import Euclidean, Metric, StateMetric, as_state_metric, metric_from_dict
from gpi.search import (
    BACKENDS,
    AnnIndex,
    MetricProgram,
    TreeIndex,
    fused_nearest_kernel,
    fused_refine_kernel,
    resolve_backend,
)

__all__ = ["GPIPolicy", "NotFittedError", "Query"]

_FORMAT = "gpi-policy/1"
_PROJECTIONS = ("sample", "curve")
_PRECISIONS = ("float32", "float64")
_NO_MASK = np.zeros((0, 0), bool)  # "no restriction", as the compiled kernels take it
_NO_EXCLUDE = np.zeros((0, 0), np.int64)
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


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
        backend: nearest-demo search, see `gpi.search`: "numpy" (reference),
            "brute" (compiled, needs numba), "blocks" (exact branch and bound on
            boxes of demo segments, compiled), "tree" (exact k-d tree), "ann"
            (approximate HNSW, needs hnswlib), "auto" (blocks when numba is there
            and the metric allows, else brute, else numpy).
        precision: "float32" (default) or "float64": how the one copy of the demo
            states and actions is stored (feature-major). Queries and all
            arithmetic are float64 either way; float32 halves the memory.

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
        actuated=None,
        attraction_gain=None,
        projection: str = "curve",
        distance_unit: str | float = "step",
        stop_at_end: bool = True,
        backend: str = "auto",
        precision: str = "float32",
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
        self.backend = backend
        self.precision = precision
        self._check_params()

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
        if self.backend not in BACKENDS:
            raise ValueError(f"backend: expected one of {BACKENDS}, got {self.backend!r}")
        if self.precision not in _PRECISIONS:
            raise ValueError(f"precision: expected one of {_PRECISIONS}, got {self.precision!r}")
        if self.metric is not None and not isinstance(self.metric, (Metric, StateMetric)):
            raise ValueError(f"metric: expected a gpi Metric or StateMetric, got {self.metric!r}")
        if self.attraction_gain is not None:
            gain = np.asarray(self.attraction_gain, dtype=np.float64)
            if gain.ndim != 1 or gain.size == 0 or not np.all(np.isfinite(gain) & (gain >= 0)):
                raise ValueError(
                    "attraction_gain: expected None or a list of finite numbers >= 0, "
                    f"got {self.attraction_gain!r}"
                )

    def get_params(self) -> dict[str, Any]:
        """The constructor arguments, as JSON-ready values (metric and schedules as dicts)."""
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
            "backend": self.backend,
            "precision": self.precision,
        }

    def __repr__(self) -> str:
        return (
            f"GPIPolicy(k={self.k}, beta={self.beta:g}, lambda1={self._lambda1!r}, "
            f"lambda2={self._lambda2!r}, projection={self.projection!r}, "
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
        demos = self._as_demos(states, actions)
        self.metric_ = as_state_metric(
            self.metric if self.metric is not None else Euclidean(), demos.state_dim
        )
        self.demos_ = demos
        self._index_demos()
        if self.distance_unit == "step":
            steps = self.segment_length_[self.segment_valid_]
            steps = steps[np.isfinite(steps) & (steps > 0)]
            self.distance_unit_ = float(np.median(steps)) if steps.size else 1.0
        else:
            self.distance_unit_ = float(self.distance_unit)
        return self

    def add(self, states, actions=None) -> GPIPolicy:
        """Append demonstrations without refitting the rest.

        The distance unit measured at `fit` is kept, so actions at queries
        whose K nearest demos are unchanged stay exactly the same.
        """
        self._check_fitted()
        new = self._as_demos(states, actions)
        if new.derived_actions != self.demos_.derived_actions:
            have = "derived tangents" if self.demos_.derived_actions else "given actions"
            raise DemoError(
                f"actions: the fitted demos use {have}; new demos must do the same "
                "(mixing them would mix action units)"
            )
        self.demos_ = self.demos_.concat(new)
        self._index_demos()
        return self

    def _as_demos(self, states, actions) -> Demos:
        if isinstance(states, Demos):
            if actions is not None:
                raise ValueError("actions: pass them inside the Demos object, not beside it")
            return states
        return Demos.from_episodes(states, actions, actuated=self.actuated)

    def _index_demos(self) -> None:
        """One copy of the demo states, feature-major in `precision`, and what the
        backend needs to search them."""
        d = self.demos_
        dtype = np.dtype(self.precision)
        self._features = np.ascontiguousarray(d.states.T, dtype=dtype)  # (n, N)
        # demos_.states is a view of that copy (row-major indexing, no second copy)
        self.demos_ = d = replace(
            d, states=self._features.T, actions=np.ascontiguousarray(d.actions, dtype=dtype)
        )
        self.attraction_gain_ = self._gain(d)
        self.backend_ = resolve_backend(self.backend, self.metric_)
        self._compose_fn = self._block_act = None
        # the exhaustive backends' per-state arrays ("blocks" needs none of them)
        self._per_state = {}
        if self.backend_ != "blocks":
            self._per_state = {
                "episode_of": d.episode_of,
                "segment_valid": self._segment_valid(),
                "segment_length": self._segment_lengths(),
            }
        if self.backend_ in ("brute", "blocks"):
            self._program = MetricProgram(self.metric_)
            self._compose_fn = compose_kernel(self.metric_, d.actuated, self.attraction_gain_)
            self._lambdas = (schedule_params(self._lambda1), schedule_params(self._lambda2))
        if self.backend_ == "brute":
            self._fused = fused_nearest_kernel(self._program)
            self._fused_rows = fused_refine_kernel(self._program)
        if self.backend_ == "blocks":
            self._blocks = BlockIndex(self._program, self._features, d.starts, d.ends)
            # what every call passes: the states, the index, the demo bounds
            self._block_index = (
                self._features,
                *self._blocks.arrays,
                d.starts,
                d.ends,
                self._blocks.block,
            )
            self._k_max = int(min(self.k, d.n_episodes))
            self._block_search = block_rows_kernel(block_search_kernel(self._program))
            if self._compose_fn is not None:
                search = block_search_kernel(self._program)
                self._block_act = block_act_kernel(search, self._compose_fn)
        if self.backend_ == "ann":
            self._ann = AnnIndex(self.metric_, d.states.astype(np.float64))
        if self.backend_ == "tree":
            if not self.metric_.geodesic:
                raise ValueError("backend 'tree': needs a geodesic metric (triangle inequality)")
            self._tree = TreeIndex(self.metric_, d.states.astype(np.float64))
            finite = self.segment_length_[np.isfinite(self.segment_length_)]
            self._max_segment = float(finite.max()) if finite.size else 0.0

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

    def _segment_valid(self) -> np.ndarray:
        valid = np.ones(self.demos_.n_states - 1, dtype=bool)
        valid[(self.demos_.ends - 1)[:-1]] = False  # no segment joins one episode to the next
        return valid

    def _segment_lengths(self) -> np.ndarray:
        """d(y_j, y_{j+1}) per segment (inf between episodes), in float64."""
        d = self.demos_
        if self.metric_.geodesic:
            S = d.states.astype(np.float64)
            lengths = self.metric_.distance(S[:-1], S[1:])
        else:  # no triangle inequality along segments: nothing can be pruned
            lengths = np.full(d.n_states - 1, np.inf)
        return np.where(self._segment_valid(), lengths, np.inf)

    def _is_last(self, j: np.ndarray) -> np.ndarray:
        """True where flat index j is the last state of its demo."""
        ends = self.demos_.ends
        return ends[np.minimum(np.searchsorted(ends, j, side="right"), ends.size - 1)] - 1 == j

    def _derived(self, name: str) -> np.ndarray:
        arr = self._per_state.get(name)
        if arr is None:  # not kept by this backend: computed when asked
            arr = {
                "episode_of": lambda: self.demos_.episode_of,
                "segment_valid": self._segment_valid,
                "segment_length": self._segment_lengths,
            }[name]()
        return arr

    @property
    def episode_of_(self) -> np.ndarray:
        """(N,) the demo of every flat state."""
        return self._derived("episode_of")

    @property
    def segment_valid_(self) -> np.ndarray:
        """(N − 1,) True where states j and j + 1 are in the same demo."""
        return self._derived("segment_valid")

    @property
    def segment_length_(self) -> np.ndarray:
        """(N − 1,) metric length of each segment, inf between demos."""
        return self._derived("segment_length")

    @property
    def tangents_(self) -> np.ndarray:
        """(N, m) the progression's tangent at every state: the demo actions, zero
        at each demo's last state when `stop_at_end`."""
        t = self.demos_.actions.astype(np.float64)
        if self.stop_at_end:
            t[self.demos_.ends - 1] = 0.0
        return t

    def _check_fitted(self) -> None:
        if self.demos_ is None:
            raise NotFittedError("policy: not fitted; call fit(states, actions) first")

    # -- queries -----------------------------------------------------------------------
    def _check_queries(self, X, name: str, ndim: int) -> np.ndarray:
        self._check_fitted()
        try:
            X = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a numeric array") from None
        n = self.demos_.state_dim
        want = f"({n},)" if ndim == 1 else f"(B, {n})"
        if X.ndim != ndim or X.shape[-1] != n:
            raise ValueError(f"{name}: expected shape {want}, got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError(f"{name}: contains NaN or inf")
        return X

    def act(self, x) -> np.ndarray:
        """The action at one state x (n,) → (m,), in the units of the demos' actions."""
        return self._actions(x, "x", 1)[0]

    def act_batch(self, X) -> np.ndarray:
        """Actions at B states (B, n) → (B, m); row b equals `act(X[b])`."""
        return self._actions(X, "X", 2)

    def _actions(self, X, name: str, ndim: int) -> np.ndarray:
        if getattr(self, "_block_act", None) is None:  # (also: not fitted yet)
            X = self._check_queries(X, name, ndim)
            return self.query(X if ndim == 2 else X[None]).action
        # search and composition in one compiled call, which checks for NaN too
        raw = X
        try:
            X = np.asarray(X, dtype=np.float64)
        except (TypeError, ValueError):
            X = None
        if X is None or X.ndim != ndim or X.shape[-1] != self.demos_.state_dim:
            self._check_queries(raw, name, ndim)  # raises, naming the problem
        rows = np.ascontiguousarray(X if ndim == 2 else X[None])
        d = self.demos_
        action, status = self._block_act(
            rows,
            *self._block_index,
            self._k_max,
            self.projection == "curve",
            d.actions,
            bool(self.stop_at_end),
            self.distance_unit_,
            float(self.beta),
            *self._lambdas,
        )
        if status == 0:
            return action
        if status == 2:
            raise ValueError(f"{name}: contains NaN or inf")
        return self.query(rows).action

    def explain(self, x) -> dict[str, np.ndarray]:
        """The terms `act(x)` summed: act(x) == Σ_k weight[k]·(progression[k] + attraction[k]).

        Keys: demo (K,), index (K,) float κ within each demo, distance (K,)
        d(x | Γ_i), weight (K,), progression (K, m), attraction (K, m),
        point (K, n) the nearest point on each demo, gradient (K, m)
        ∇_{x'} d_rob at x toward that point, action (m,).
        """
        x = self._check_queries(x, "x", 1)
        q = self.query(x[None])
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
        The runtime's subsampling passes `demo_mask` and its suppression
        `exclude`, which the "blocks" backend uses as they are (no (B, N) mask).
        """
        X = np.asarray(X, dtype=np.float64)
        demo, flat, dist = self.search(X, state_mask, demo_mask=demo_mask, exclude=exclude)
        return self._compose(X, demo, flat, dist)

    def search(
        self,
        X: np.ndarray,
        state_mask: np.ndarray | None = None,
        *,
        demo_mask: np.ndarray | None = None,
        exclude: np.ndarray | None = None,
    ):
        """The nearest-demo search alone: (demo (B, K), flat fractional index, distance).

        Distances to every state, per-demo min and argmin, the curve projection
        if asked, top-K demos. Masks as `query`.
        """
        X = np.asarray(X, dtype=np.float64)
        self._check_restrictions(X.shape[0], state_mask, demo_mask, exclude)
        if self.backend_ == "blocks":
            return self._blocks_search(X, state_mask, demo_mask, exclude)
        if demo_mask is not None or exclude is not None:
            state_mask = self._dense_mask(X.shape[0], state_mask, demo_mask, exclude)
        d = self.demos_
        if self.backend_ == "brute":
            from gpi.search import kernels

            B, N, E = X.shape[0], d.n_states, d.n_episodes
            D, dmin = np.empty((B, N)), np.empty((B, E))
            amin = np.empty((B, E), dtype=np.int64)
            mask = np.zeros((0, 0), bool) if state_mask is None else np.asarray(state_mask, bool)
            X = np.ascontiguousarray(X)
            if self._fused is not None:  # generated for this metric: one fused pass
                self._fused(X, self._features, d.starts, d.ends, mask, D, dmin, amin)
            else:
                pr = self._program
                kernels()["nearest_per_demo"](
                    X,
                    self._features,
                    d.starts,
                    d.ends,
                    mask,
                    pr.kinds,
                    pr.weights,
                    pr.periods,
                    pr.ptr,
                    pr.idx,
                    D,
                    dmin,
                    amin,
                )
        elif self.backend_ == "tree":
            return self._tree_search(X, state_mask)
        elif self.backend_ == "ann":
            return self._ann_search(X, state_mask)
        else:
            D, dmin = self._numpy_distances(X, state_mask)
            amin = None
        return self._nearest_demos(X, D, dmin, amin)

    def _check_restrictions(self, B, state_mask, demo_mask, exclude) -> None:
        d = self.demos_
        for name, arr, cols in (
            ("state_mask", state_mask, d.n_states),
            ("demo_mask", demo_mask, d.n_episodes),
        ):
            if arr is not None and np.shape(arr) != (B, cols):
                raise ValueError(f"{name}: expected shape ({B}, {cols}), got {np.shape(arr)}")
        if exclude is not None:
            ex = np.asarray(exclude)
            if ex.ndim != 2 or ex.shape[0] != B or ex.dtype.kind not in "iu":
                raise ValueError(f"exclude: expected ({B}, L) integers, got {ex.dtype} {ex.shape}")
            if ex.size and not (-1 <= ex.min() and ex.max() < d.n_states):
                raise ValueError(f"exclude: state indices must be in [-1, {d.n_states})")

    def _dense_mask(self, B, state_mask, demo_mask, exclude) -> np.ndarray:
        """One (B, N) mask from the three ways of restricting the demo states."""
        d = self.demos_
        mask = np.ones((B, d.n_states), bool) if state_mask is None else np.array(state_mask, bool)
        if demo_mask is not None:
            mask &= np.repeat(np.asarray(demo_mask, bool), d.lengths, axis=1)
        if exclude is not None:
            ex = np.asarray(exclude, np.int64)
            rows, cols = np.nonzero(ex >= 0)
            mask[rows, ex[rows, cols]] = False
        return mask

    def _blocks_search(self, X, state_mask, demo_mask=None, exclude=None):
        """Exact top-K demos by branch and bound on the demo blocks' boxes (`gpi.bounds`)."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        smask = _NO_MASK if state_mask is None else np.ascontiguousarray(state_mask, bool)
        dmask = _NO_MASK if demo_mask is None else np.ascontiguousarray(demo_mask, bool)
        excl = _NO_EXCLUDE if exclude is None else np.ascontiguousarray(exclude, np.int64)
        B, K = X.shape[0], self._k_max
        curve = self.projection == "curve"
        while True:
            demo, flat, dist, found = self._block_search(
                X, *self._block_index, smask, dmask, excl, K, curve
            )
            least = int(found[0]) if B == 1 else int(found.min()) if B else K
            if least >= K:
                return demo, flat, dist
            if least == 0:
                raise ValueError("state_mask: excludes every demo state for some query")
            K = least  # fewer demos allowed for some row: the same K for the batch

    def _numpy_distances(self, X, state_mask):
        """Exhaustive: (D (B, N) to every state, masked to inf; per-demo minima (B, E))."""
        D = self.metric_.pairwise(X, self.demos_.states)
        if state_mask is not None:
            D = np.where(state_mask, D, np.inf)
        return D, np.minimum.reduceat(D, self.demos_.starts, axis=1)

    def _tree_search(self, X, state_mask):
        """Exact top-K demos from a k-d tree on a lower-bounding embedding.

        Fetch the k nearest states in the embedding (k grows ×4 as needed).
        Every unfetched state is at least e_max (the k-th embedding distance)
        away under the metric, so once e_max exceeds τ, the K-th best per-demo
        distance among the fetched states (plus half the longest segment for the
        curve projection), the K best demos, their nearest states and every
        segment that could beat them are among the fetched states.
        """
        d = self.demos_
        N, E = d.n_states, d.n_episodes
        slack = 0.5 * self._max_segment if self.projection == "curve" else 0.0
        U = self._tree.embed(X)
        B = X.shape[0]
        demos, flats, dists = [], [], []
        k = min(N, max(32, 8 * self.k))
        first_e, first_j = self._tree.tree.query(U, k)
        first_e, first_j = np.atleast_2d(first_e), np.atleast_2d(first_j)
        for b in range(B):
            x = X[b]
            mask = None if state_mask is None else np.asarray(state_mask[b], bool)
            n_avail = E if mask is None else int(np.logical_or.reduceat(mask, d.starts).sum())
            if n_avail == 0:
                raise ValueError("state_mask: excludes every demo state for some query")
            K = min(self.k, n_avail)
            kk, e, j = k, first_e[b], first_j[b]
            while True:
                if mask is not None:
                    keep = mask[j]
                    jj = j[keep]
                else:
                    jj = j
                dt, ep, firsts = self._group_fetched(x, jj)
                exhaustive = kk >= N
                if firsts.size >= K or exhaustive:
                    tau = np.partition(dt[firsts], K - 1)[K - 1] if firsts.size >= K else np.inf
                    if exhaustive or e[-1] - slack > tau:
                        break
                kk = min(N, 4 * kk)
                e, j = self._tree.tree.query(U[b], kk)
            top, flat, dist = self._top_from_fetched(x, jj, dt, ep, firsts, mask, K)
            demos.append(top)
            flats.append(flat)
            dists.append(dist)
        return np.array(demos), np.array(flats), np.array(dists)

    def _group_fetched(self, x, jj):
        """True distances to fetched states jj; `firsts` picks each demo's nearest
        (ties to the lowest index, as the exhaustive paths)."""
        dt = self.metric_.distance(x, self.demos_.states[jj])
        ep = self.episode_of_[jj]
        order = np.lexsort((jj, dt, ep))
        firsts = order[np.r_[True, ep[order][1:] != ep[order][:-1]]] if jj.size else order
        return dt, ep, firsts

    def _top_from_fetched(self, x, jj, dt, ep, firsts, mask, K):
        """The K best demos from fetched states (with the curve projection on the
        segments touching them)."""
        E = self.demos_.n_episodes
        best_d = np.full(E, np.inf)
        best_i = np.zeros(E)
        best_d[ep[firsts]] = dt[firsts]
        best_i[ep[firsts]] = jj[firsts]
        if self.projection == "curve":
            self._tree_refine(x, jj, mask, best_d.copy(), K, best_d, best_i)
        top = np.lexsort((np.arange(E), best_d))[:K]
        return top, best_i[top], best_d[top]

    def _ann_search(self, X, state_mask):
        """Approximate top-K demos: the ANN index's neighbours, grouped by demo.

        Rows where they hold fewer than K demos fall back to the exact numpy path.
        """
        labels = self._ann.query(X)
        out_demo, out_flat, out_dist = [], [], []
        for b in range(X.shape[0]):
            x, jj = X[b], labels[b]
            mask = None if state_mask is None else np.asarray(state_mask[b], bool)
            if mask is not None:
                jj = jj[mask[jj]]
            dt, ep, firsts = self._group_fetched(x, jj)
            if firsts.size < self.k:  # too few demos among the neighbours: exact instead
                D, dm = self._numpy_distances(x[None], None if mask is None else mask[None])
                demo, flat, dist = self._nearest_demos(x[None], D, dm, None)
                demo, flat, dist = demo[0], flat[0], dist[0]
            else:
                demo, flat, dist = self._top_from_fetched(x, jj, dt, ep, firsts, mask, self.k)
            out_demo.append(demo)
            out_flat.append(flat)
            out_dist.append(dist)
        return np.array(out_demo), np.array(out_flat), np.array(out_dist)

    def _tree_refine(self, x, fetched, mask, rmin, K, best_d, best_i) -> None:
        """The curve projection on the segments that touch a fetched state."""
        d = self.demos_
        seg = np.concatenate([fetched - 1, fetched])
        seg = np.unique(seg[(seg >= 0) & (seg < d.n_states - 1)])
        if seg.size == 0:
            return
        ends = np.concatenate([seg, seg + 1])
        Dend = self.metric_.distance(x, d.states[ends])
        if mask is not None:
            Dend = np.where(mask[ends], Dend, np.inf)
        self._refine_segments(x, seg, Dend[: seg.size], Dend[seg.size :], rmin, K, best_d, best_i)

    def _nearest_demos(self, X, D, dmin, amin):
        """Top-K demos per row: (demo (B, K), flat fractional index, distance)."""
        d = self.demos_
        B = X.shape[0]
        n_ok = np.isfinite(dmin).sum(axis=1)
        if np.any(n_ok == 0):
            raise ValueError("state_mask: excludes every demo state for some query")
        K = int(min(self.k, n_ok.min()))
        if self.backend_ == "brute" and self._fused_rows is not None:
            demo = np.empty((B, K), dtype=np.int64)
            flat, dist = np.empty((B, K)), np.empty((B, K))
            self._fused_rows(
                X,
                self._features,
                D,
                dmin,
                amin,
                self.segment_length_,
                self.segment_valid_,
                d.starts,
                d.ends,
                K,
                self.projection == "curve",
                demo,
                flat,
                dist,
            )
            return demo, flat, dist
        demo = np.empty((B, K), dtype=np.int64)
        flat = np.empty((B, K))
        dist = np.empty((B, K))
        ep = self.episode_of_
        for b in range(B):
            row, rmin = D[b], dmin[b]
            if amin is not None:
                argmin = amin[b]
            else:
                hits = np.flatnonzero(row == rmin[ep])  # first hit per demo is its argmin
                hit_ep = ep[hits]
                first = np.ones(hits.size, dtype=bool)
                first[1:] = hit_ep[1:] != hit_ep[:-1]
                argmin = np.zeros(d.n_episodes, dtype=np.int64)
                argmin[hit_ep[first]] = hits[first]
            best_d = rmin.copy()
            best_i = argmin.astype(float)
            if self.projection == "curve":
                self._refine_on_segments(X[b], row, rmin, K, best_d, best_i)
            order = np.lexsort((np.arange(d.n_episodes), best_d))[:K]
            demo[b], flat[b], dist[b] = order, best_i[order], best_d[order]
        return demo, flat, dist

    def _refine_on_segments(self, x, row, rmin, K, best_d, best_i) -> None:
        """Exact nearest point on each candidate demo's polyline (updates best_d/best_i).

        A point at fraction s of segment j is at least max(D_j − s·L_j,
        D_{j+1} − (1−s)·L_j) ≥ (D_j + D_{j+1} − L_j)/2 away (triangle
        inequality, geodesic interpolation), so only segments whose bound
        beats their demo's nearest state, in demos that can still enter the
        top K, are solved.
        """
        seg = np.arange(self.demos_.n_states - 1)
        self._refine_segments(x, seg, row[:-1], row[1:], rmin, K, best_d, best_i)

    def _refine_segments(self, x, seg, Da, Db, rmin, K, best_d, best_i) -> None:
        """Solve the segments `seg` (endpoint distances Da, Db) whose bound can beat
        their demo's nearest state within the top K; keep each demo's best point."""
        usable = self.segment_valid_[seg] & np.isfinite(Da) & np.isfinite(Db)
        with np.errstate(invalid="ignore"):  # inf − inf on masked states; not usable anyway
            bound = np.where(usable, 0.5 * (Da + Db - self.segment_length_[seg]), np.inf)
        kth = np.partition(rmin, K - 1)[K - 1]
        seg_ep = self.episode_of_[seg]
        cand = seg[(bound < rmin[seg_ep]) & (bound <= kth)]
        if cand.size == 0:
            return
        s, dseg = self._solve_segments(x, cand)
        cep = self.episode_of_[cand]
        better = dseg < best_d[cep]
        if not np.any(better):
            return
        cand, s, dseg, cep = cand[better], s[better], dseg[better], cep[better]
        order = np.lexsort((dseg, cep))
        first = np.ones(order.size, dtype=bool)
        first[1:] = cep[order][1:] != cep[order][:-1]
        pick = order[first]
        best_d[cep[pick]] = dseg[pick]
        best_i[cep[pick]] = cand[pick] + s[pick]

    def _solve_segments(self, x, seg) -> tuple[np.ndarray, np.ndarray]:
        """argmin over s ∈ [0, 1] of d(x, interp(y_j, y_{j+1}, s)) for segments j."""
        if self.backend_ == "brute":
            from gpi.search import kernels

            s, dseg = np.empty(seg.size), np.empty(seg.size)
            pr = self._program
            kernels()["solve_segments"](
                x,
                self._features,
                seg,
                pr.kinds,
                pr.weights,
                pr.periods,
                pr.ptr,
                pr.idx,
                s,
                dseg,
            )
            return s, dseg
        S = self.demos_.states
        a, b = S[seg].astype(np.float64), S[seg + 1].astype(np.float64)
        m = self.metric_
        if len(m.terms) == 1 and isinstance(m.terms[0].metric, Euclidean):
            t = m.terms[0]
            idx = np.asarray(t.index)
            v = b[:, idx] - a[:, idx]
            vv = np.sum(v * v, axis=1)
            w = x[idx] - a[:, idx]
            s = np.clip(
                np.divide(np.sum(w * v, axis=1), vv, out=np.zeros_like(vv), where=vv > 0), 0, 1
            )
            return s, m.distance(x, m.interpolate(a, b, s))
        # Golden-section search: d along a segment is convex for sums of norms
        # (and for wrapped angles away from the antipode).
        f = lambda s: m.distance(x, m.interpolate(a, b, s))
        lo, hi = np.zeros(len(seg)), np.ones(len(seg))
        c, e = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
        fc, fe = f(c), f(e)
        for _ in range(40):  # the bracket shrinks by 0.618 per pass: 4e-9 after 40
            left = fc < fe
            # left: [lo, e] keeps c as its upper point; right: [c, hi] keeps e as its lower
            hi, lo = np.where(left, e, hi), np.where(left, lo, c)
            c, e = (
                np.where(left, hi - _GOLDEN * (hi - lo), e),
                np.where(left, c, lo + _GOLDEN * (hi - lo)),
            )
            # one new point per segment: f at c (left) or at e (right)
            new = f(np.where(left, c, e))
            fc, fe = np.where(left, new, fe), np.where(left, fc, new)
        s = 0.5 * (lo + hi)
        cands = np.stack([s, np.zeros_like(s), np.ones_like(s)])
        vals = np.stack([f(s), f(cands[1]), f(cands[2])])
        pick = np.argmin(vals, axis=0)
        cols = np.arange(len(seg))
        return cands[pick, cols], vals[pick, cols]

    # -- flows -------------------------------------------------------------------------
    def _compose(self, X, demo, flat, dist) -> Query:
        if self._compose_fn is not None:  # compiled twin of the lines below
            d = self.demos_
            B, K = demo.shape
            n, m = d.state_dim, d.action_dim
            weight, point = np.empty((B, K)), np.empty((B, K, n))
            progression, attraction = np.empty((B, K, m)), np.empty((B, K, m))
            action = np.empty((B, m))
            self._compose_fn(
                np.ascontiguousarray(X, dtype=np.float64),
                demo,
                flat,
                dist,
                self._features,
                d.actions,
                d.ends,
                bool(self.stop_at_end),
                self.distance_unit_,
                float(self.beta),
                *self._lambdas,
                weight,
                point,
                progression,
                attraction,
                action,
            )
            index = flat - d.starts[demo]
            return Query(demo, index, dist, weight, point, progression, attraction, action)
        point, progression, attraction = self.flows(X, flat, dist)
        weight = softmax_weights(dist / self.distance_unit_, float(self.beta))
        # an explicit sum over K (not einsum, whose kernels pick their summation
        # order by shape): one query gives the same bits alone or in a batch
        action = np.sum(weight[..., None] * (progression + attraction), axis=1)
        index = flat - self.demos_.starts[demo]
        return Query(demo, index, dist, weight, point, progression, attraction, action)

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
        t0, t1 = d.actions[j0].astype(np.float64), d.actions[j1].astype(np.float64)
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
        self._check_fitted()
        d = self.demos_
        index = {"tree": "_tree", "ann": "_ann", "blocks": "_blocks"}.get(self.backend_)
        index_bytes = getattr(self, index).nbytes if index else 0
        arrays = (
            self._features,  # demos_.states is a view of it
            d.actions,
            d.starts,
            d.ends,
            d.actuated,
            *self._per_state.values(),
        )
        return int(sum(a.nbytes for a in arrays)) + index_bytes

    def save(self, path: str | os.PathLike, metadata: dict | None = None) -> None:
        """Everything needed to act, as .npz arrays + a JSON header (no pickle).

        `metadata` (JSON-serialisable) is stored beside it, e.g. a task adapter's
        configuration; `load` returns it as `policy.metadata_`.
        """
        self._check_fitted()
        d = self.demos_
        meta = {
            "metadata": metadata or {},
            "format": _FORMAT,
            "params": self.get_params(),
            "fitted_metric": self.metric_.to_dict(),
            "actuated": actuated_to_list(d.actuated),
            "derived_actions": bool(d.derived_actions),
            "distance_unit_": self.distance_unit_,
        }
        arrays = {"states": d.states, "actions": d.actions, "ends": d.ends}
        write_npz(path, arrays, meta)

    @classmethod
    def load(cls, path: str | os.PathLike) -> GPIPolicy:
        """A policy saved by `save`, acting exactly as it did."""
        arrays, meta = read_npz(path)
        if meta.get("format") != _FORMAT:
            raise ValueError(f"{path}: format {meta.get('format')!r}, expected {_FORMAT!r}")
        p = dict(meta["params"])
        p.setdefault("precision", "float64")  # files from before the option kept float64
        p["metric"] = metric_from_dict(p["metric"]) if p["metric"] is not None else None
        policy = cls(**p)
        ends = arrays["ends"].astype(np.int64)
        starts = np.concatenate([[0], ends[:-1]])
        demos = Demos(
            states=arrays["states"],
            actions=arrays["actions"],
            starts=starts,
            ends=ends,
            actuated=np.array([-1 if i is None else i for i in meta["actuated"]], np.int64),
            derived_actions=bool(meta["derived_actions"]),
        )
        policy.metric_ = as_state_metric(metric_from_dict(meta["fitted_metric"]), demos.state_dim)
        policy.demos_ = demos
        policy._index_demos()
        policy.distance_unit_ = float(meta["distance_unit_"])
        policy.metadata_ = meta.get("metadata", {})
        return policy
