"""The exhaustive backends: distances to every demo state.

"numpy" is the reference (broadcasting, segment reductions, no extra
dependency); "brute" computes the same in one compiled pass per query, the
curve projection and the top-K included. Both also serve the candidate-based
backends ("tree", "ann"), which reuse the numpy refinement on the states they
fetch.
"""

from __future__ import annotations

import numpy as np

from gpi.search.base import CompiledIndex, Restriction, SearchIndex, Segments, padded
from gpi.search.solver import solve_segments

__all__ = ["NumpyIndex", "BruteIndex"]


class NumpyIndex(SearchIndex):
    """Every distance by broadcasting, then per-demo minima (`np.minimum.reduceat`)."""

    name = "numpy"

    def __init__(self, metric, demos, F, projection):
        super().__init__(metric, demos, F, projection)
        self.segments = Segments(metric, demos)

    @property
    def nbytes(self) -> int:
        return self.segments.nbytes

    def _search(self, X, K, restriction):
        mask = None if restriction is None else restriction.dense(self.demos)
        D = self.metric.pairwise(X, self.demos.states)
        if mask is not None:
            D = np.where(mask, D, np.inf)
        dmin = np.minimum.reduceat(D, self.demos.starts, axis=1)
        return self._top_k(X, D, dmin, K)

    def _top_k(self, X, D, dmin, K):
        """Per row: its own K_b = min(K, demos it may use), refined on the curve."""
        d = self.demos
        ep = self.segments.episode_of
        rows = []
        for b in range(X.shape[0]):
            row, rmin = D[b], dmin[b]
            Kb = int(min(K, np.isfinite(rmin).sum()))
            if Kb == 0:
                rows.append((np.zeros(0, np.int64), np.zeros(0), np.zeros(0)))
                continue
            hits = np.flatnonzero(row == rmin[ep])  # first hit per demo is its argmin
            hit_ep = ep[hits]
            first = np.ones(hits.size, dtype=bool)
            first[1:] = hit_ep[1:] != hit_ep[:-1]
            argmin = np.zeros(d.n_episodes, dtype=np.int64)
            argmin[hit_ep[first]] = hits[first]
            best_d = rmin.copy()
            best_i = argmin.astype(float)
            if self.curve:
                seg = np.arange(d.n_states - 1)
                self._refine(X[b], seg, row[:-1], row[1:], rmin, Kb, best_d, best_i)
            order = np.lexsort((np.arange(d.n_episodes), best_d))[:Kb]
            rows.append((order, best_i[order], best_d[order]))
        return padded(rows, K)

    def _refine(self, x, seg, Da, Db, rmin, K, best_d, best_i) -> None:
        """Exact nearest point on each candidate demo's polyline (updates best_d/best_i).

        A point at fraction s of segment j is at least max(D_j − s·L_j,
        D_{j+1} − (1−s)·L_j) ≥ (D_j + D_{j+1} − L_j)/2 away (triangle
        inequality, geodesic interpolation), so only segments whose bound
        beats their demo's nearest state, in demos that can still enter the
        top K, are solved.
        """
        sg = self.segments
        usable = sg.valid[seg] & np.isfinite(Da) & np.isfinite(Db)
        with np.errstate(invalid="ignore"):  # inf − inf on masked states; not usable anyway
            bound = np.where(usable, 0.5 * (Da + Db - sg.length[seg]), np.inf)
        kth = np.partition(rmin, K - 1)[K - 1]
        seg_ep = sg.episode_of[seg]
        cand = seg[(bound < rmin[seg_ep]) & (bound <= kth)]
        if cand.size == 0:
            return
        S = self.demos.states
        s, dseg = solve_segments(
            self.metric, x, S[cand].astype(np.float64), S[cand + 1].astype(np.float64)
        )
        cep = sg.episode_of[cand]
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

    # -- for the candidate-based backends ----------------------------------------------
    def _group_fetched(self, x, jj):
        """True distances to fetched states jj; `firsts` picks each demo's nearest
        (ties to the lowest index, as the exhaustive paths)."""
        dt = self.metric.distance(x, self.demos.states[jj])
        ep = self.segments.episode_of[jj]
        order = np.lexsort((jj, dt, ep))
        firsts = order[np.r_[True, ep[order][1:] != ep[order][:-1]]] if jj.size else order
        return dt, ep, firsts

    def _top_from_fetched(self, x, jj, dt, ep, firsts, mask, K):
        """The K best demos from fetched states (with the curve projection on the
        segments touching them)."""
        d = self.demos
        E = d.n_episodes
        best_d = np.full(E, np.inf)
        best_i = np.zeros(E)
        best_d[ep[firsts]] = dt[firsts]
        best_i[ep[firsts]] = jj[firsts]
        if self.curve:
            rmin = best_d.copy()
            seg = np.concatenate([jj - 1, jj])
            seg = np.unique(seg[(seg >= 0) & (seg < d.n_states - 1)])
            if seg.size:
                ends = np.concatenate([seg, seg + 1])
                Dend = self.metric.distance(x, d.states[ends])
                if mask is not None:
                    Dend = np.where(mask[ends], Dend, np.inf)
                self._refine(x, seg, Dend[: seg.size], Dend[seg.size :], rmin, K, best_d, best_i)
        top = np.lexsort((np.arange(E), best_d))[:K]
        return top, best_i[top], best_d[top]

    def _exact_row(self, x, restriction: Restriction | None, K):
        """One row by the exhaustive numpy path (the fallback of approximate search)."""
        demo, flat, dist = NumpyIndex._search(self, x[None], K, restriction)
        keep = demo[0] >= 0
        return demo[0][keep], flat[0][keep], dist[0][keep]


class BruteIndex(CompiledIndex, NumpyIndex):
    """The exhaustive search compiled (numba): distances, per-demo minima, the curve
    projection and the top-K in one call, into preallocated buffers."""

    name = "brute"

    def __init__(self, metric, demos, F, projection, program):
        super().__init__(metric, demos, F, projection)
        self._compiled(program)

    def _search(self, X, K, restriction):
        d = self.demos
        B, N, E = X.shape[0], d.n_states, d.n_episodes
        mask = np.zeros((0, 0), bool) if restriction is None else restriction.dense(d)
        D, dmin = np.empty((B, N)), np.empty((B, E))
        amin = np.empty((B, E), dtype=np.int64)
        X = np.ascontiguousarray(X, dtype=np.float64)
        self.kernels.nearest(X, self.F, d.starts, d.ends, mask, D, dmin, amin, *self.program)
        demo = np.empty((B, K), dtype=np.int64)
        flat, dist = np.empty((B, K)), np.empty((B, K))
        sg = self.segments
        self.kernels.rows(X, self.F, D, dmin, amin, sg.length, sg.valid, d.starts, d.ends, K,
                          self.curve, demo, flat, dist, *self.program, self.n_cuts)  # fmt: skip
        return demo, flat, dist
