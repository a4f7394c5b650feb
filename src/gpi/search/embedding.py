"""Candidate-based backends on a Euclidean embedding that bounds the metric from below.

"tree": a k-d tree (scipy cKDTree) fetches nearest states until the bound
proves the answer exact; "ann": HNSW (hnswlib, one thread, fixed seed)
fetches a fixed number of neighbours, approximate, for millions of states.
Both refine the fetched states with the numpy reference code.
"""

from __future__ import annotations

import numpy as np

from gpi.metrics import StateMetric, compiled_kind
from gpi.search.base import padded
from gpi.search.exhaustive import NumpyIndex

__all__ = ["lower_bound_embedding", "TreeIndex", "AnnIndex"]


def lower_bound_embedding(metric: StateMetric, X: np.ndarray) -> np.ndarray:
    """u(x) with ‖u(x) − u(y)‖ ≤ d(x, y): Euclidean terms as w·x, angles as chords.

    Angle coordinates embed as w·r·(cos(x/r), sin(x/r)), r = period/2π, whose
    chord 2r·sin(|Δ|/2r) ≤ |Δ|; then d = Σ_t w_t d_t ≥ Σ_t ‖Δu_t‖ ≥ ‖Δu‖.
    """
    parts = []
    for t, idx in zip(metric.terms, metric._idx):
        kind = compiled_kind(t.metric)
        if kind not in ("euclidean", "angle", "axial_angle"):
            raise ValueError(
                f"metric term {t.name!r} ({t.metric.kind}) has no distance-bounding "
                "Euclidean embedding; use backend 'brute' or 'numpy'"
            )
        v = X[..., idx]
        if kind != "euclidean":
            r = t.metric.period / (2.0 * np.pi)
            parts += [t.weight * r * np.cos(v / r), t.weight * r * np.sin(v / r)]
        else:
            parts.append(t.weight * v)
    return np.ascontiguousarray(np.concatenate(parts, axis=-1))


class TreeIndex(NumpyIndex):
    """Exact top-K demos from a k-d tree on `lower_bound_embedding`.

    Fetch the k nearest states in the embedding (k grows ×4 as needed). Every
    unfetched state is at least e_max (the k-th embedding distance) away under
    the metric, so once e_max exceeds τ, the K-th best per-demo distance among
    the fetched states (plus half the longest segment for the curve
    projection), the K best demos, their nearest states and every segment
    that could beat them are among the fetched states.
    """

    name = "tree"

    def __init__(self, metric, demos, F, projection):
        from scipy.spatial import cKDTree

        if not metric.geodesic:
            raise ValueError("backend 'tree': needs a geodesic metric (triangle inequality)")
        super().__init__(metric, demos, F, projection)
        try:
            self.tree = cKDTree(lower_bound_embedding(metric, demos.states.astype(np.float64)))
        except ValueError as exc:
            raise ValueError(f"backend 'tree': {exc}") from None
        finite = self.segments.length[np.isfinite(self.segments.length)]
        self._max_segment = float(finite.max()) if finite.size else 0.0

    @property
    def nbytes(self) -> int:
        t = self.tree
        return int(t.data.nbytes + t.indices.nbytes) + self.segments.nbytes

    def _search(self, X, K, restriction):
        d = self.demos
        N, E = d.n_states, d.n_episodes
        slack = 0.5 * self._max_segment if self.curve else 0.0
        U = lower_bound_embedding(self.metric, X)
        mask_all = None if restriction is None else restriction.dense(d)
        k0 = min(N, max(32, 8 * K))
        first_e, first_j = self.tree.query(U, k0)
        first_e, first_j = np.atleast_2d(first_e), np.atleast_2d(first_j)
        rows = []
        for b in range(X.shape[0]):
            x = X[b]
            mask = None if mask_all is None else mask_all[b]
            n_avail = E if mask is None else int(np.logical_or.reduceat(mask, d.starts).sum())
            Kb = min(K, n_avail)
            if Kb == 0:
                rows.append((np.zeros(0, np.int64), np.zeros(0), np.zeros(0)))
                continue
            kk, e, j = k0, first_e[b], first_j[b]
            while True:
                jj = j if mask is None else j[mask[j]]
                dt, ep, firsts = self._group_fetched(x, jj)
                exhaustive = kk >= N
                if firsts.size >= Kb or exhaustive:
                    tau = np.partition(dt[firsts], Kb - 1)[Kb - 1] if firsts.size >= Kb else np.inf
                    if exhaustive or e[-1] - slack > tau:
                        break
                kk = min(N, 4 * kk)
                e, j = self.tree.query(U[b], kk)
            rows.append(self._top_from_fetched(x, jj, dt, ep, firsts, mask, Kb))
        return padded(rows, K)


class AnnIndex(NumpyIndex):
    """HNSW (hnswlib) on `lower_bound_embedding`; one thread and a fixed seed, so
    the same demos give the same index and the same answers. Approximate: a
    fixed number of neighbours per query, grouped by demo; rows where they
    hold fewer demos than asked fall back to the exact numpy path."""

    name = "ann"
    exact = False

    def __init__(self, metric, demos, F, projection, neighbours=256, M=16, ef_construction=100):
        import hnswlib

        super().__init__(metric, demos, F, projection)
        try:
            U = lower_bound_embedding(metric, demos.states.astype(np.float64))
        except ValueError as exc:
            raise ValueError(f"backend 'ann': {exc}") from None
        self.neighbours = int(min(neighbours, len(U)))
        self.index = hnswlib.Index(space="l2", dim=U.shape[1])
        self.index.init_index(
            max_elements=len(U), M=M, ef_construction=ef_construction, random_seed=0
        )
        self.index.add_items(U, np.arange(len(U)), num_threads=1)
        self.index.set_ef(max(self.neighbours, 64))
        self.index.set_num_threads(1)
        self._bytes = int(U.nbytes + len(U) * M * 2 * 4)  # vectors + level-0 links

    @property
    def nbytes(self) -> int:
        return self._bytes + self.segments.nbytes

    def query_states(self, X: np.ndarray) -> np.ndarray:
        """(B, neighbours) state indices, nearest first."""
        U = lower_bound_embedding(self.metric, X)
        labels, _ = self.index.knn_query(U, k=self.neighbours, num_threads=1)
        return labels.astype(np.int64)

    def _search(self, X, K, restriction):
        d = self.demos
        labels = self.query_states(X)
        mask_all = None if restriction is None else restriction.dense(d)
        rows = []
        for b in range(X.shape[0]):
            x, jj = X[b], labels[b]
            mask = None if mask_all is None else mask_all[b]
            if mask is not None:
                jj = jj[mask[jj]]
            dt, ep, firsts = self._group_fetched(x, jj)
            if firsts.size < K:  # too few demos among the neighbours: exact instead
                rows.append(
                    self._exact_row(x, None if restriction is None else restriction.row(b), K)
                )
            else:
                rows.append(self._top_from_fetched(x, jj, dt, ep, firsts, mask, K))
        return padded(rows, K)
