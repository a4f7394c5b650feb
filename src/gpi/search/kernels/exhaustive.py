"""The exhaustive search ("brute"): every state, then the segments beside the best ones."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpi.search.kernels.curve import _PREP, solve
from gpi.search.kernels.distance import dist
from gpi.search.program import HEAD

__all__ = ["nearest", "refine", "rows"]


@njit(nogil=True, cache=True, error_model="numpy")
def nearest(X, F, starts, ends, mask, D, dmin, amin, PI, PF):
    """One pass over the states: distance, then each demo's min and argmin."""
    XT = X.T
    use_mask = mask.shape[0] > 0
    for b in range(X.shape[0]):
        for e in range(starts.size):
            best = np.inf
            arg = starts[e]
            for j in range(starts[e], ends[e]):
                d = dist(XT, b, F, j, PI, PF)
                if use_mask and not mask[b, j]:
                    d = np.inf
                D[b, j] = d
                if d < best:
                    best = d
                    arg = j
            dmin[b, e] = best
            amin[b, e] = arg


@njit(nogil=True, cache=True, error_model="numpy")
def refine(XT, b, F, row, rmin, seg_len, seg_valid, starts, ends, K, best_d, best_i, PI, PF, cuts,
           prep):  # fmt: skip
    """The curve projection on segments whose bound (D_j + D_j+1 − L_j)/2 can beat
    their demo's nearest state and the K-th best."""
    kth = np.sort(rmin)[K - 1]
    for e in range(starts.size):
        for j in range(starts[e], ends[e] - 1):
            if not seg_valid[j]:
                continue
            a = row[j]
            z = row[j + 1]
            if not (np.isfinite(a) and np.isfinite(z)):
                continue
            bound = 0.5 * (a + z - seg_len[j])
            if not (bound < rmin[e] and bound <= kth):
                continue
            best, best_s = solve(XT, b, F, j, PI, PF, cuts, prep, np.inf)
            if best < best_d[e]:
                best_d[e] = best
                best_i[e] = j + best_s


@njit(nogil=True, cache=True, error_model="numpy")
def rows(X, F, D, dmin, amin, seg_len, seg_valid, starts, ends, K, curve,
         out_demo, out_flat, out_dist, PI, PF, n_cuts):  # fmt: skip
    """Per row: K_b = min(K, demos allowed in row b); refine (if curve), then the K_b
    best demos, ties to the lower demo index; slots past K_b get demo −1."""
    XT = X.T
    E = starts.size
    cuts = np.empty(max(n_cuts, 1))
    prep = np.empty(_PREP * PI[HEAD, 0])
    for b in range(X.shape[0]):
        best_d = dmin[b].copy()
        best_i = np.empty(E)
        n_ok = 0
        for e in range(E):
            best_i[e] = amin[b, e]
            if np.isfinite(best_d[e]):
                n_ok += 1
        Kb = min(K, n_ok)
        if curve and Kb > 0:
            refine(XT, b, F, D[b], dmin[b], seg_len, seg_valid, starts, ends, Kb, best_d,
                   best_i, PI, PF, cuts, prep)  # fmt: skip
        taken = np.zeros(E, np.bool_)
        for k in range(K):
            if k >= Kb:
                out_demo[b, k] = -1
                out_flat[b, k] = np.nan
                out_dist[b, k] = np.inf
                continue
            arg = -1
            for e in range(E):
                if taken[e]:
                    continue
                if arg < 0 or best_d[e] < best_d[arg]:
                    arg = e
            taken[arg] = True
            out_demo[b, k] = arg
            out_flat[b, k] = best_i[arg]
            out_dist[b, k] = best_d[arg]
