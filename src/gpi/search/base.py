"""The search interface every backend implements, and the restrictions it takes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from gpi.demos import Demos
from gpi.metrics import StateMetric

__all__ = ["CompiledIndex", "Restriction", "SearchIndex", "Segments"]


@dataclass(frozen=True)
class Restriction:
    """Which demo states each of B queries may use (all by default).

    `state_mask` (B, N) bool, True where allowed; `demo_mask` (B, E) bool, True
    for allowed demos; `exclude` (B, L) int, flat state indices left out (−1:
    none). Backends that can use the compact forms as they are (no (B, N)
    mask) do; the others ask for `dense`.
    """

    state_mask: np.ndarray | None = None
    demo_mask: np.ndarray | None = None
    exclude: np.ndarray | None = None

    @classmethod
    def checked(cls, B: int, demos: Demos, state_mask=None, demo_mask=None, exclude=None):
        """The restriction for B queries, validated; None when nothing is restricted."""
        if state_mask is None and demo_mask is None and exclude is None:
            return None
        arrays = {}
        for name, arr, cols in (
            ("state_mask", state_mask, demos.n_states),
            ("demo_mask", demo_mask, demos.n_episodes),
        ):
            if arr is None:
                arrays[name] = None
                continue
            a = np.asarray(arr)
            if a.shape != (B, cols):
                raise ValueError(f"{name}: expected shape ({B}, {cols}), got {a.shape}")
            if a.dtype != bool:
                raise ValueError(f"{name}: expected a boolean array, got {a.dtype}")
            arrays[name] = np.ascontiguousarray(a)
        ex = None
        if exclude is not None:
            ex = np.asarray(exclude)
            if ex.ndim != 2 or ex.shape[0] != B or ex.dtype.kind not in "iu":
                raise ValueError(f"exclude: expected ({B}, L) integers, got {ex.dtype} {ex.shape}")
            vals = ex.ravel().tolist() if ex.size <= 256 else (ex.min(), ex.max())
            if ex.size and not (-1 <= min(vals) and max(vals) < demos.n_states):
                raise ValueError(f"exclude: state indices must be in [-1, {demos.n_states})")
            ex = np.ascontiguousarray(ex, dtype=np.int64)
        return cls(arrays["state_mask"], arrays["demo_mask"], ex)

    def dense(self, demos: Demos) -> np.ndarray:
        """One (B, N) mask from the three ways of restricting the demo states."""
        B = next(
            a.shape[0] for a in (self.state_mask, self.demo_mask, self.exclude) if a is not None
        )
        mask = (
            np.ones((B, demos.n_states), bool)
            if self.state_mask is None
            else self.state_mask.copy()
        )
        if self.demo_mask is not None:
            mask &= np.repeat(self.demo_mask, demos.lengths, axis=1)
        if self.exclude is not None:
            rows, cols = np.nonzero(self.exclude >= 0)
            mask[rows, self.exclude[rows, cols]] = False
        return mask

    def row(self, b: int) -> Restriction:
        """The restriction of query b alone (a batch of one)."""
        pick = lambda a: None if a is None else a[b : b + 1]
        return Restriction(pick(self.state_mask), pick(self.demo_mask), pick(self.exclude))


class Segments:
    """Per-state tables the exhaustive backends use: the demo of every state, whether
    segment (j, j + 1) lies inside a demo, and its metric length (inf between
    demos, and everywhere for metrics without a triangle inequality)."""

    def __init__(self, metric: StateMetric, demos: Demos):
        valid = self.validity(demos)
        if metric.geodesic:
            S = demos.states.astype(np.float64)
            lengths = metric.distance(S[:-1], S[1:])
        else:  # nothing can be pruned along segments
            lengths = np.full(valid.size, np.inf)
        self.episode_of = demos.episode_of
        self.valid = valid
        self.length = np.where(valid, lengths, np.inf)

    @staticmethod
    def validity(demos: Demos) -> np.ndarray:
        """(N − 1,) True where states j and j + 1 are in the same demo."""
        valid = np.ones(max(demos.n_states - 1, 0), dtype=bool)
        valid[(demos.ends - 1)[:-1]] = False  # no segment joins one episode to the next
        return valid

    @property
    def nbytes(self) -> int:
        return int(self.episode_of.nbytes + self.valid.nbytes + self.length.nbytes)


class SearchIndex:
    """Nearest-demo search over fitted demos under one metric.

    Built from the metric, the demos (states stored feature-major as `F`
    (n, N), `demos.states` a view of it) and the projection ("sample": the
    nearest state; "curve": the nearest point of the piecewise-linear curve).
    `search(X, k, restriction)` answers B queries at once; row b gets the
    min(k, demos allowed in row b) best demos, and rows never change each
    other's result. Returns demo (B, K) int (−1 in slots past a row's count),
    flat (B, K) the fractional flat index of each nearest point (NaN there),
    distance (B, K) d(x | Γ) (inf there), K = min(k, E), with columns that no
    row fills dropped.
    """

    name: ClassVar[str] = ""
    exact: ClassVar[bool] = True
    # the per-segment tables, where the backend keeps them (the exhaustive ones)
    segments: Segments | None = None

    def __init__(self, metric: StateMetric, demos: Demos, F: np.ndarray, projection: str):
        self.metric = metric
        self.demos = demos
        self.F = F
        self.curve = projection == "curve"

    def search(self, X: np.ndarray, k: int, restriction: Restriction | None = None):
        demo, flat, dist = self._search(X, int(min(k, self.demos.n_episodes)), restriction)
        return finish(demo, flat, dist)

    def _search(self, X, K, restriction):
        raise NotImplementedError

    def query(self, X: np.ndarray, k: int, restriction: Restriction | None, flows,
              threads: int = 1):  # fmt: skip
        """The search and, where `composes`, the composition of its flows: (demo, flat,
        distance, composed) with composed = `compose`'s tuple, or None (the caller
        composes). Backends with a compiled search do both in one call, a batch on up
        to `threads` threads."""
        demo, flat, dist = self.search(X, k, restriction)
        if not self.composes:
            return demo, flat, dist, None
        return demo, flat, dist, self.compose(X, demo, flat, dist, flows)

    def act(self, X: np.ndarray, k: int, flows, threads: int = 1) -> np.ndarray | None:
        """Search and composition in one compiled call, for unrestricted queries, where
        the backend has one; None otherwise (the caller searches, then composes)."""
        return None

    @property
    def composes(self) -> bool:
        """True when `compose` is compiled here (else the caller composes in numpy)."""
        return False

    def compose(self, X, demo, flat, dist, flows) -> tuple[np.ndarray, ...]:
        """The compiled twin of `GPIPolicy.flows` and its weighted sum for the search's
        answer: (weight (B, K), point (B, K, n), progression, attraction (B, K, m),
        action (B, m)); `flows` as `act` takes them. Only where `composes`."""
        raise NotImplementedError(f"backend {self.name!r}: no compiled composition")

    @property
    def nbytes(self) -> int:
        """Bytes held beyond the demo states and actions."""
        return 0


class CompiledIndex:
    """What the compiled backends share: the metric as arrays (`MetricProgram`) and,
    where the metric allows, the compiled composition of the flows."""

    composition: tuple | None = None  # `MetricProgram.compose_arrays`, set by make_index

    def _compiled(self, program) -> None:
        from gpi.search import kernels  # numba: an optional dependency

        kernels.announce_compilation()
        self.kernels = kernels
        self.program = program.arrays  # (PI, PF)
        self.n_cuts = program.n_cuts

    @property
    def composes(self) -> bool:
        return self.composition is not None

    def compose(self, X, demo, flat, dist, flows) -> tuple[np.ndarray, ...]:
        B, K = demo.shape
        n, m = self.F.shape[0], flows[0].shape[1]
        out = (np.empty((B, K)), np.empty((B, K, n)), np.empty((B, K, m)), np.empty((B, K, m)),
               np.empty((B, m)))  # fmt: skip
        A, stop, unit, beta, weighting, l1, l2 = flows
        self.kernels.compose(np.ascontiguousarray(X, dtype=np.float64), demo, flat, dist,
                             self.F, A, self.demos.ends, stop, unit, beta, weighting, l1, l2,
                             *out,
                             self.composition)  # fmt: skip
        return out


def finish(demo: np.ndarray, flat: np.ndarray, dist: np.ndarray, *more: np.ndarray):
    """Check every row found a demo; drop trailing columns that no row fills (of `more`
    too: arrays (B, K, ...) beside the search's answer, e.g. its composed flows)."""
    if demo.shape[0] == 1 and demo.shape[1] and demo[0, -1] >= 0:  # one query, all filled
        return (demo, flat, dist, *more)
    if demo.size == 0 or demo[:, -1].min() >= 0:  # every slot filled (the usual case)
        return (demo, flat, dist, *more)
    filled = demo >= 0
    if demo.shape[1] and not np.all(filled[:, 0]):
        b = int(np.flatnonzero(~filled[:, 0])[0])
        raise ValueError(
            f"query row {b}: no demo state at a finite distance: the distance overflows "
            "(a coordinate far beyond the demos' range) or a restriction excludes every "
            "demo state"
        )
    width = int(filled.sum(axis=1).max()) if demo.size else demo.shape[1]
    out = (demo, flat, dist, *more)
    if width < demo.shape[1]:
        out = tuple(a[:, :width] for a in out)
    return out


def padded(rows: list[tuple[np.ndarray, np.ndarray, np.ndarray]], K: int):
    """Per-row results of different lengths into (B, K) arrays, −1 / NaN / inf past each."""
    B = len(rows)
    demo = np.full((B, K), -1, dtype=np.int64)
    flat = np.full((B, K), np.nan)
    dist = np.full((B, K), np.inf)
    for b, (d, f, s) in enumerate(rows):
        n = len(d)
        demo[b, :n], flat[b, :n], dist[b, :n] = d, f, s
    return demo, flat, dist
