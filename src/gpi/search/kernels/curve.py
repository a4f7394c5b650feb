"""The curve projection's solver: the nearest point of a segment, exactly, by
golden-section search on the pieces where the distance is convex."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpi.search.kernels.distance import segdist, wrap
from gpi.search.program import (
    ANGLE,
    CKIND,
    COSINE,
    CPER,
    CW,
    EUCLID,
    FIRST,
    HEAD,
    IDX,
    LAST,
    MIXED_COSINE_CUTS,
    QUAT,
    TKIND,
    TPER,
    TPTR,
)

__all__ = ["cut_points", "golden", "golden_direct", "golden_table", "prepare", "segval", "solve"]


_ABOVE_MARGIN = 1e-9  # relative: how far above a limit a chord bound must be (`_above`)
_PREP = 6  # values per coordinate slot in `prepare`'s table


@njit(cache=True, error_model="numpy")
def prepare(XT, b, F, j, PI, PF, prep):
    """For metrics of Euclidean and angle terms: per coordinate slot the query's value x,
    the segment's start a and step (b − a, or wrap(a − b) on angles), the period (0 for
    Euclidean), the term's weight and where the slot sits in its term (1 first, 2
    last, 3 both) into `prep`, so that golden section reads one small table (`segval`
    then gives segdist's bits); False for other metrics."""
    if not PI[HEAD, 2]:
        return False
    for c in range(PI[HEAD, 0]):
        f = PI[IDX, c]
        a = np.float64(F[f, j])
        r = _PREP * c
        prep[r] = XT[f, b]
        prep[r + 1] = a
        if PI[CKIND, c] == EUCLID:
            prep[r + 2] = np.float64(F[f, j + 1]) - a
            prep[r + 3] = 0.0
        else:
            prep[r + 2] = wrap(a - np.float64(F[f, j + 1]), PF[CPER, c])
            prep[r + 3] = PF[CPER, c]
        prep[r + 4] = PF[CW, c]
        prep[r + 5] = PI[FIRST, c] + 2 * PI[LAST, c]
    return True


@njit(cache=True, error_model="numpy")
def segval(prep, n, s):
    """segdist from `prepare`'s table of n slots: e = x − (a + s·(b − a)) (wrap(x − (a −
    s·w)) on angles), summed as segdist sums them."""
    total = 0.0
    acc = 0.0
    started = False
    for c in range(n):
        r = _PREP * c
        per = prep[r + 3]
        if per == 0.0:
            e = prep[r] - (prep[r + 1] + s * prep[r + 2])
        else:
            e = wrap(prep[r] - (prep[r + 1] - s * prep[r + 2]), per)
        where = prep[r + 5]
        acc = e * e if where == 1.0 or where == 3.0 else acc + e * e
        if where >= 2.0:
            d = prep[r + 4] * np.sqrt(acc)
            total = total + d if started else d
            started = True
    return total


@njit(cache=True, error_model="numpy")
def _golden(XT, b, F, j, a, z, PI, PF, prep, prepared, limit):
    """Golden-section search of s in [a, z] (d convex there), then the better of it and
    the two ends: (distance, s). Inlined into `golden_table` and `golden_direct` with
    `prepared` a constant, so each holds one distance and no branch between them (the
    branch made the loop twice as slow); the distance has one call site (compiled once).

    `limit`: once convexity proves every value the search would return exceeds it
    (`_above`), stop and return (inf, 0): a caller that only uses answers at or below
    `limit` gets the same result (inf: run to the end). The two ends are measured
    first, so that a bound exists from the first pass (the answer is the same: which
    point is measured when changes no value)."""
    g = (np.sqrt(5.0) - 1.0) / 2.0
    check = limit < np.inf
    n = PI[HEAD, 0]
    lo = a
    hi = z
    c = hi - g * (hi - lo)
    f = lo + g * (hi - lo)
    fa = 0.0
    fz = 0.0
    fc = 0.0
    ff = 0.0
    flo = 0.0  # d at lo and hi (the ends at first; then points the search measured)
    fhi = 0.0
    new_c = True
    # steps 0, 1: the two ends; 2, 3: d(c), d(f); 4..43: one new point per pass (the
    # bracket shrinks to 4e-9); 44: the middle, then the better of it and the ends
    for step in range(45):
        if step == 0:
            p = a
        elif step == 1:
            p = z
        elif step == 2:
            p = c
        elif step == 3:
            p = f
        elif step < 44:
            if fc < ff:
                hi = f
                fhi = ff
                f = c
                ff = fc
                c = hi - g * (hi - lo)
                p = c
                new_c = True
            else:
                lo = c
                flo = fc
                c = f
                fc = ff
                f = lo + g * (hi - lo)
                p = f
                new_c = False
        else:
            p = 0.5 * (lo + hi)
        d = segval(prep, n, p) if prepared else segdist(XT, b, F, j, p, PI, PF)
        if step == 0:
            fa = d
            flo = d
        elif step == 1:
            fz = d
            fhi = d
        elif step == 2:
            fc = d
        elif step < 44:
            if step == 3:
                ff = d
            elif new_c:
                fc = d
            else:
                ff = d
            if check and _above(lo, c, f, hi, flo, fc, ff, fhi, limit):
                return np.inf, 0.0
        else:
            best = d
            best_s = p
            if fa < best:
                best = fa
                best_s = a
            if fz < best:
                best = fz
                best_s = z
            return best, best_s
    return np.inf, 0.0  # not reached (step 44 returns); numba types every path


@njit(cache=True, error_model="numpy")
def _above(lo, c, f, hi, flo, fc, ff, fhi, limit):
    """True when d, convex on [lo, hi] and measured at lo < c < f < hi, provably
    exceeds `limit` everywhere the minimum can be.

    The minimum lies beside the least measured point: in [lo, f] when fc < ff, else in
    [c, hi]. On each side of that point d lies above the chord through it and its other
    neighbour, extended (convexity); each chord's least value on the side is at the
    far end. The margin covers rounding (d is convex up to a few ulps)."""
    if fc < ff:
        if not (c > lo and f > c):
            return False
        left = fc - (ff - fc) * (c - lo) / (f - c)  # chord (c, f) at lo
        right = fc + (fc - flo) * (f - c) / (c - lo)  # chord (lo, c) at f
    else:
        if not (f > c and hi > f):
            return False
        left = ff - (fhi - ff) * (f - c) / (hi - f)  # chord (f, hi) at c
        right = ff + (ff - fc) * (hi - f) / (f - c)  # chord (c, f) at hi
    return min(left, right) > limit + _ABOVE_MARGIN * abs(limit)


@njit(cache=True, error_model="numpy")
def golden_table(XT, b, F, j, a, z, PI, PF, prep, limit):
    """Golden section on `prepare`'s table (Euclidean and angle terms)."""
    return _golden(XT, b, F, j, a, z, PI, PF, prep, True, limit)


@njit(cache=True, error_model="numpy")
def golden_direct(XT, b, F, j, a, z, PI, PF, prep, limit):
    """Golden section on segdist (metrics with quaternion or cosine terms)."""
    return _golden(XT, b, F, j, a, z, PI, PF, prep, False, limit)


@njit(cache=True, error_model="numpy")
def golden(XT, b, F, j, a, z, PI, PF, prep, prepared, limit):
    if prepared:
        return golden_table(XT, b, F, j, a, z, PI, PF, prep, limit)
    return golden_direct(XT, b, F, j, a, z, PI, PF, prep, limit)


@njit(cache=True, error_model="numpy")
def cut_points(XT, b, F, j, PI, PF, cuts):
    """Where a term of d(x, p(s)) may stop being convex along segment j (see the module
    doc), into `cuts`; returns their number (values outside (0, 1) are skipped later)."""
    nt = PI[HEAD, 1]
    n = 0
    mixed = nt > 1
    for t in range(nt):
        kind = PI[TKIND, t]
        c0, c1 = PI[TPTR, t], PI[TPTR, t + 1]
        if kind == ANGLE:
            per = PF[TPER, t]
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(F[f, j])
                w = wrap(a - np.float64(F[f, j + 1]), per)
                r = wrap(XT[f, b] - a, per)
                k = 2.0
                if w > 0.0:
                    k = (0.5 * per - r) / w
                elif w < 0.0:
                    k = (-0.5 * per - r) / w
                cuts[n] = k
                n += 1
        elif kind == QUAT or kind == COSINE:
            qd = 0.0
            al = 0.0
            be = 0.0
            ga = 0.0
            de = 0.0
            ep = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(F[f, j])
                z = np.float64(F[f, j + 1])
                x = XT[f, b]
                first = c == c0
                if kind == QUAT:
                    qd = a * z if first else qd + a * z
                    al = x * a if first else al + x * a
                    be = x * z if first else be + x * z
                else:
                    dz = z - a
                    al = x * a if first else al + x * a
                    be = x * dz if first else be + x * dz
                    ga = a * a if first else ga + a * a
                    de = a * dz if first else de + a * dz
                    ep = dz * dz if first else ep + dz * dz
            k = 2.0
            if kind == QUAT:
                sg = -1.0 if qd < 0 else 1.0
                th = np.arccos(min(abs(qd), 1.0))
                be = sg * be
                if np.sin(th) < 1e-9:
                    if al != be:
                        k = al / (al - be)
                else:
                    u = np.arctan2(-al * np.sin(th), be - al * np.cos(th))
                    if u <= 0.0:
                        u = u + np.pi
                    k = u / th
                cuts[n] = k
                n += 1
            else:
                den = be * de - al * ep
                if den != 0.0:
                    k = (al * de - be * ga) / den
                cuts[n] = k
                n += 1
                if mixed:
                    for i in range(1, MIXED_COSINE_CUTS):
                        cuts[n] = i / MIXED_COSINE_CUTS
                        n += 1
    return n


@njit(cache=True, error_model="numpy")
def solve(XT, b, F, j, PI, PF, cuts, prep, limit):
    """The nearest point of segment j to query b: (distance, s). `cuts` and `prep`:
    scratch buffers of `MetricProgram.n_cuts` and _PREP × (coordinate slots) values.
    `limit`: the caller uses only answers at or below it; a piece of the segment whose
    values provably all exceed it gives inf (inf: every piece is solved to the end).
    Only for convex pieces: with a cosine term every piece is solved to the end."""
    nt = PI[HEAD, 1]
    if nt == 1 and PI[TKIND, 0] == EUCLID:  # closed form
        vv = 0.0
        wv = 0.0
        for c in range(PI[TPTR, 0], PI[TPTR, 1]):
            f = PI[IDX, c]
            a = np.float64(F[f, j])
            dz = np.float64(F[f, j + 1]) - a
            vv = dz * dz if c == PI[TPTR, 0] else vv + dz * dz
            wv = (XT[f, b] - a) * dz if c == PI[TPTR, 0] else wv + (XT[f, b] - a) * dz
        vv = 0.0 + vv
        s = 0.0
        if vv > 0:
            s = min(max((0.0 + wv) / vv, 0.0), 1.0)
        return segdist(XT, b, F, j, s, PI, PF), s
    prepared = prepare(XT, b, F, j, PI, PF, prep)
    n = cut_points(XT, b, F, j, PI, PF, cuts)
    for t in range(nt):
        if PI[TKIND, t] == COSINE:  # pieces not convex: no proof from chords
            limit = np.inf
    for i in range(1, n):  # sort the cut points (a handful)
        v = cuts[i]
        m = i - 1
        while m >= 0 and cuts[m] > v:
            cuts[m + 1] = cuts[m]
            m -= 1
        cuts[m + 1] = v
    best = np.inf
    best_s = 0.0
    lo = 0.0
    for m in range(n):
        k = cuts[m]
        if k > lo and k < 1.0:
            d, s = golden(XT, b, F, j, lo, k, PI, PF, prep, prepared, limit)
            if d < best:
                best = d
                best_s = s
            lo = k
    d, s = golden(XT, b, F, j, lo, 1.0, PI, PF, prep, prepared, limit)
    if d < best:
        best = d
        best_s = s
    return best, best_s
