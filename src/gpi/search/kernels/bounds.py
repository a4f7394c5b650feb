"""Box bounds ("blocks"): lower bounds of the distance from a query to a box of
states and to a segment."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpi.search.kernels.distance import wrap
from gpi.search.program import (
    CINV,
    CKIND,
    CPER,
    CW,
    EUCLID,
    FIRST,
    HEAD,
    IDX,
    LAST,
    QUAT,
    SLACK,
    TKIND,
    TPER,
    TPTR,
    TW,
)

__all__ = ["bound", "bound_terms", "segbound"]


_KEEP = 1.0 - SLACK  # a bound times this still bounds the distance (see program.SLACK)


@njit(inline="always", cache=True, error_model="numpy")
def _arc_gap(x, lo, hi, per, inv):
    """The gap from angle x to the arc from lo to hi on a circle of period per (inv =
    1 / per). r ∈ [0, PI, PF): where x sits past lo; the arc is [0, hi − lo] (all of it
    when hi − lo ≥ P, then the gap is ≤ 0; rounding that leaves r just outside
    [0, PI, PF) also gives ≤ 0)."""
    r = x - lo
    r = r - per * np.floor(r * inv)
    return max(min(r - (hi - lo), per - r), 0.0)


@njit(inline="always", cache=True, error_model="numpy")
def _gap(x, lo, hi, kind, per, inv):
    """Per coordinate, the gap from x to [lo, hi]; on a circle, to the arc."""
    if kind == EUCLID:  # branch-free: one of the two gaps is 0
        return max(lo - x, 0.0) + max(x - hi, 0.0)
    return _arc_gap(x, lo, hi, per, inv)


@njit(inline="always", cache=True, error_model="numpy")
def bound(XT, b, NB, i, PI, PF):
    """A lower bound of the distance from query b to anything in tree node i's box:
    per term the gaps to the box, summed as the metric sums its terms."""
    if PI[HEAD, 2]:  # Euclidean and angle terms: one loop over the coordinates
        h = NB.shape[1] // 2
        total = 0.0
        acc = 0.0
        started = False
        for c in range(PI[HEAD, 0]):
            f = PI[IDX, c]
            g = _gap(XT[f, b], np.float64(NB[i, f]), np.float64(NB[i, h + f]), PI[CKIND, c],
                     PF[CPER, c], PF[CINV, c])  # fmt: skip
            single = PI[FIRST, c] and PI[LAST, c]  # one coordinate needs no root (g >= 0)
            acc = g if single else (g * g if PI[FIRST, c] else acc + g * g)
            if PI[LAST, c]:
                d = PF[CW, c] * (acc if single else np.sqrt(acc))
                total = total + d if started else d
                started = True
        return total
    return bound_terms(XT, b, NB, i, PI, PF)


@njit(inline="always", cache=True, error_model="numpy")
def bound_terms(XT, b, NB, i, PI, PF):
    """`bound` term by term (quaternion terms)."""
    nt = PI[HEAD, 1]
    h = NB.shape[1] // 2
    total = 0.0
    for t in range(nt):
        kind = PI[TKIND, t]
        c0, c1 = PI[TPTR, t], PI[TPTR, t + 1]
        if kind == QUAT:
            # the largest |⟨x, q⟩| over q in the box (the box holds each state up to
            # sign and the arcs between them, `blocks._block_boxes`): ≥ the true one
            qa = 0.0
            qb = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                u = XT[f, b] * np.float64(NB[i, f])
                v = XT[f, b] * np.float64(NB[i, h + f])
                qa += max(u, v)
                qb += min(u, v)
            d = PF[TW, t] * (2.0 * np.arccos(min(max(qa, -qb, 0.0), 1.0)))
        else:  # one call site of the inlined gap (compile time)
            single = c1 - c0 == 1  # one coordinate needs no root (the gap is >= 0)
            acc = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                g = _gap(XT[f, b], np.float64(NB[i, f]), np.float64(NB[i, h + f]), kind,
                         PF[TPER, t], PF[CINV, c])  # fmt: skip
                acc = g if single else (g * g if c == c0 else acc + g * g)
            d = PF[TW, t] * (acc if single else np.sqrt(acc))
        total = d if t == 0 else total + d
    return total


@njit(cache=True, error_model="numpy")
def segbound(XT, b, F, j, PI, PF):
    """The same bound over segment j's own box (its two ends, angles unwrapped); a
    quaternion term counts 0 (a valid bound: the node boxes bound the arcs)."""
    total = 0.0
    acc = 0.0
    started = False
    for c in range(PI[HEAD, 0]):
        kind = PI[CKIND, c]
        if kind == QUAT:
            continue
        f = PI[IDX, c]
        a = np.float64(F[f, j])
        z = np.float64(F[f, j + 1])
        if kind == EUCLID:
            g = max(min(a, z) - XT[f, b], 0.0) + max(XT[f, b] - max(a, z), 0.0)
        else:
            w = wrap(a - z, PF[CPER, c])
            g = _arc_gap(XT[f, b], min(a, a - w), max(a, a - w), PF[CPER, c], PF[CINV, c])
        single = PI[FIRST, c] and PI[LAST, c]  # one coordinate needs no root (the gap is >= 0)
        acc = g if single else (g * g if PI[FIRST, c] else acc + g * g)
        if PI[LAST, c]:
            d = PF[CW, c] * (acc if single else np.sqrt(acc))
            total = total + d if started else d
            started = True
    return total
