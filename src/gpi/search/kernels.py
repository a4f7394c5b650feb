"""The compiled kernels: ordinary numba functions of the metric given as arrays.

A metric reaches the kernels as `MetricProgram.arrays` (P): term t has kind
`PI[TKIND, t]` (Euclidean, angle, quaternion, cosine), weight, period (angles)
and coordinates `idx[PI[TPTR, t]:PI[TPTR, t + 1]]`; the same facts per coordinate slot
let metrics of Euclidean and angle terms (most of them) run as one flat loop
over their coordinates, which has fewer branches and dependent loads than a
loop over terms. Every function loops over the metric's arrays, so one
compilation serves every metric, weight vector and gain (numba caches the
machine code on disk, `cache=True`, beside this module or in
`NUMBA_CACHE_DIR`); nothing is generated or imported at run time.

Sums run in the order numpy's reference adds a handful of terms (the first
term, then the others one by one), so the compiled backends return the same
bits as the numpy reference.

What is here: the distance from a query to a state (`dist`), between
consecutive states (`seglen`), to a point on a segment (`segdist`); the curve
projection's solver (`solve`); the exhaustive search ("brute": `nearest`,
`rows`); the branch and bound ("blocks": `search`, `block_rows`, with the box
bounds `bound`, `segbound`); the composition of the flows (`compose`) and the
search and composition in one call (`act`).

The solver. Along a segment, d(x, p(s)) is convex in s for sums of weighted
norms of affine functions, which is what Euclidean terms are. An angle
coordinate's wrapped difference is affine in s except where the query's
antipode passes (the difference jumps from +P/2 to −P/2, a local maximum of
the distance); a quaternion term 2·arccos|⟨q, slerp(s)⟩| is convex in s
except where ⟨q, slerp(s)⟩ = 0 (a maximum, π). So the segment is cut at
those points and golden-section search runs on each piece, where the sum is
convex: the minimum found is the exact one (to the bracket, 4e-9 of the
piece). A cosine term is unimodal alone (one critical point of ⟨x, p(s)⟩/|p(s)|,
in closed form, is cut at), but not convex: beside other terms each piece is
also cut in 8, and the answer is the best local minimum found (not a proof).
The curve phase filters a visited block's segments by (D_j + D_j+1 − L)/2 with
L the block's longest segment, then with the segment's own length. The branch
and bound gives each solve a limit (no answer above it can change
the K best); on a convex piece the search stops as soon as the chords through
its measured points prove the piece's minimum lies above the limit.

The query of row b is read as `XT[:, b]` (XT = X.T, feature-major as the demo
states F (n, N)), so one distance function serves a query and a demo state.
"""

from __future__ import annotations

import os
import sys

import numpy as np
from numba import njit

from gpi.flows import INVERSE_DISTANCE_EPS, schedule_value
from gpi.metrics import _EPS
from gpi.search.program import (
    ANGLE,
    CINV,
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
    PULL_ANGLE,
    PULL_EUCLID,
    PULL_QUAT,
    QUAT,
    SLACK,
    TKIND,
    TPER,
    TPTR,
    TW,
)

__all__ = ["nearest", "rows", "search", "block_rows", "block_lengths", "compose", "act", "solve"]

_KEEP = 1.0 - SLACK  # a bound times this still bounds the distance (see program.SLACK)
_ABOVE_MARGIN = 1e-9  # relative: how far above a limit a chord bound must be (`_above`)


# -- one term at a time ----------------------------------------------------------------
@njit(inline="always", cache=True, error_model="numpy")
def wrap(v, per):
    """np.mod(v + per/2, per) − per/2, bit for bit as numpy: fmod, then + per when < 0."""
    half = 0.5 * per
    v = v + half
    if v >= per:
        v = v - per if v < 2.0 * per else np.fmod(v, per)
    elif v < 0.0:
        if v < -per:
            v = np.fmod(v, per)
        if v < 0.0:
            v = v + per
    return v - half


@njit(inline="always", cache=True, error_model="numpy")
def between(U, u, V, v, PI, PF):
    """d(U[:, u], V[:, v]) under the metric (PI, PF), feature-major arrays, columns u, v."""
    if PI[HEAD, 2]:  # Euclidean and angle terms: one loop over the coordinates
        total = 0.0
        acc = 0.0
        started = False
        for c in range(PI[HEAD, 0]):
            f = PI[IDX, c]
            e = np.float64(U[f, u]) - np.float64(V[f, v])
            if PI[CKIND, c] == ANGLE:
                e = wrap(e, PF[CPER, c])
            acc = e * e if PI[FIRST, c] else acc + e * e
            if PI[LAST, c]:
                d = PF[CW, c] * np.sqrt(acc)
                total = total + d if started else d
                started = True
        return total
    return between_terms(U, u, V, v, PI, PF)


@njit(inline="always", cache=True, error_model="numpy")
def between_terms(U, u, V, v, PI, PF):
    """`between` term by term, for metrics with quaternion or cosine terms."""
    nt = PI[HEAD, 1]
    total = 0.0
    for t in range(nt):
        kind = PI[TKIND, t]
        c0, c1 = PI[TPTR, t], PI[TPTR, t + 1]
        if kind == EUCLID or kind == ANGLE:
            acc = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                e = np.float64(U[f, u]) - np.float64(V[f, v])
                if kind == ANGLE:
                    e = wrap(e, PF[TPER, t])
                acc = e * e if c == c0 else acc + e * e
            d = PF[TW, t] * np.sqrt(acc)
        else:
            dot = 0.0
            na = 0.0
            nb = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(U[f, u])
                b = np.float64(V[f, v])
                dot = a * b if c == c0 else dot + a * b
                na = a * a if c == c0 else na + a * a
                nb = b * b if c == c0 else nb + b * b
            if kind == QUAT:
                d = PF[TW, t] * (2.0 * np.arccos(min(abs(dot), 1.0)))
            else:
                d = PF[TW, t] * (1.0 - dot / max(np.sqrt(na) * np.sqrt(nb), _EPS))
        total = d if t == 0 else total + d
    return total


@njit(inline="always", cache=True, error_model="numpy")
def dist(XT, b, F, j, PI, PF):
    """Query b to demo state j."""
    return between(XT, b, F, j, PI, PF)


@njit(inline="always", cache=True, error_model="numpy")
def seglen(F, j, PI, PF):
    """Demo state j to state j + 1."""
    return between(F, j, F, j + 1, PI, PF)


@njit(inline="always", cache=True, error_model="numpy")
def slerp_weights(F, j0, j1, c0, c1, coords, row, s):
    """(wa, wb, sign of b) of the slerp from state j0 to j1 at s over the coordinates
    coords[row, c0:c1], as Quaternion.interpolate (b sign-aligned; linear where the arc
    is tiny)."""
    qd = 0.0
    for c in range(c0, c1):
        f = coords[row, c]
        p = np.float64(F[f, j0]) * np.float64(F[f, j1])
        qd = p if c == c0 else qd + p
    qs = -1.0 if qd < 0 else 1.0
    qh = np.arccos(min(abs(qd), 1.0))
    qn = np.sin(qh)
    if qn < 1e-9:
        return 1.0 - s, s, qs
    return np.sin((1.0 - s) * qh) / qn, np.sin(s * qh) / qn, qs


@njit(inline="always", cache=True, error_model="numpy")
def segdist(XT, b, F, j, s, PI, PF):
    """Query b to the point at fraction s of segment (j, j + 1), along each term's geodesic."""
    nt = PI[HEAD, 1]
    total = 0.0
    for t in range(nt):
        kind = PI[TKIND, t]
        c0, c1 = PI[TPTR, t], PI[TPTR, t + 1]
        if kind == EUCLID or kind == ANGLE:
            acc = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(F[f, j])
                z = np.float64(F[f, j + 1])
                if kind == EUCLID:
                    e = XT[f, b] - (a + s * (z - a))
                else:
                    per = PF[TPER, t]
                    e = wrap(XT[f, b] - (a - s * wrap(a - z, per)), per)
                acc = e * e if c == c0 else acc + e * e
            d = PF[TW, t] * np.sqrt(acc)
        else:
            if kind == QUAT:
                wa, wb, qs = slerp_weights(F, j, j + 1, c0, c1, PI, IDX, s)
            dot = 0.0
            na = 0.0
            nb = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                a = np.float64(F[f, j])
                z = np.float64(F[f, j + 1])
                if kind == QUAT:
                    v = wa * a + wb * qs * z
                else:
                    v = a + s * (z - a)
                q = XT[f, b]
                dot = q * v if c == c0 else dot + q * v
                na = q * q if c == c0 else na + q * q
                nb = v * v if c == c0 else nb + v * v
            if kind == QUAT:
                d = PF[TW, t] * (2.0 * np.arccos(min(abs(dot), 1.0)))
            else:
                d = PF[TW, t] * (1.0 - dot / max(np.sqrt(na) * np.sqrt(nb), _EPS))
        total = d if t == 0 else total + d
    return total


# -- the curve projection --------------------------------------------------------------
_PREP = 6  # values per coordinate slot in `prepare`'s table


@njit(inline="always", cache=True, error_model="numpy")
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


@njit(inline="always", cache=True, error_model="numpy")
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


@njit(inline="always", cache=True, error_model="numpy")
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


@njit(inline="always", cache=True, error_model="numpy")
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


@njit(inline="always", cache=True, error_model="numpy")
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


# -- the exhaustive search ("brute") ---------------------------------------------------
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


# -- box bounds ("blocks") -------------------------------------------------------------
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
        elif c1 - c0 == 1:  # one coordinate needs no root (the gap is >= 0)
            f = PI[IDX, c0]
            d = PF[TW, t] * _gap(XT[f, b], np.float64(NB[i, f]), np.float64(NB[i, h + f]),
                                  kind, PF[TPER, t], PF[CINV, c0])  # fmt: skip
        else:
            acc = 0.0
            for c in range(c0, c1):
                f = PI[IDX, c]
                g = _gap(XT[f, b], np.float64(NB[i, f]), np.float64(NB[i, h + f]), kind,
                         PF[TPER, t], PF[CINV, c])  # fmt: skip
                acc = g * g if c == c0 else acc + g * g
            d = PF[TW, t] * np.sqrt(acc)
        total = d if t == 0 else total + d
    return total


@njit(inline="always", cache=True, error_model="numpy")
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


# -- the branch and bound ("blocks") ---------------------------------------------------
@njit(nogil=True, cache=True, error_model="numpy")
def block_lengths(F, bstart, bdemo, ends, block, PI, PF):
    """Per block, the longest of its segments (j, j + 1), as `seglen` gives them (0
    for a block without one): (D_j + D_j+1 − that)/2 bounds the bound the curve
    phase uses, so a segment it rules out needs no length of its own."""
    out = np.zeros(bstart.size)
    for i in range(bstart.size):
        e = bdemo[i]
        for j in range(bstart[i], min(bstart[i] + block, ends[e] - 1)):
            out[i] = max(out[i], seglen(F, j, PI, PF))
    return out


@njit(inline="always", cache=True, error_model="numpy")
def bdemo_of(j, starts):
    """The demo holding flat state j (binary search in the demo starts)."""
    lo = 0
    hi = starts.size - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if starts[mid] <= j:
            lo = mid
        else:
            hi = mid - 1
    return lo


@njit(inline="always", cache=True, error_model="numpy")
def heap_push(hd, hi, hs, d, i):
    """A binary min-heap of (bound, node) in hd/hi[:hs]: add one, sifted up."""
    pos = hs
    while pos > 0:
        up = (pos - 1) // 2
        if hd[up] <= d:
            break
        hd[pos] = hd[up]
        hi[pos] = hi[up]
        pos = up
    hd[pos] = d
    hi[pos] = i
    return hs + 1


@njit(inline="always", cache=True, error_model="numpy")
def heap_pop(hd, hi, hs):
    """Drop the root (least bound): the last entry to the root, sifted down."""
    hs -= 1
    if hs == 0:
        return hs
    d = hd[hs]
    i = hi[hs]
    pos = 0
    while True:
        c = 2 * pos + 1
        if c >= hs:
            break
        if c + 1 < hs and hd[c + 1] < hd[c]:
            c += 1
        if hd[c] >= d:
            break
        hd[pos] = hd[c]
        hi[pos] = hi[c]
        pos = c
    hd[pos] = d
    hi[pos] = i
    return hs


@njit(inline="always", cache=True, error_model="numpy")
def push(topd, tope, ntop, K, e, d):
    """Keep the K best (distance, demo) pairs sorted; demo e's distance became d."""
    pos = -1
    for r in range(ntop):
        if tope[r] == e:
            pos = r
    if pos < 0:
        if ntop < K:
            pos = ntop
            ntop += 1
        elif d < topd[K - 1] or (d == topd[K - 1] and e < tope[K - 1]):
            pos = K - 1
        else:
            return ntop
    topd[pos] = d
    tope[pos] = e
    while pos > 0 and (
        topd[pos] < topd[pos - 1] or (topd[pos] == topd[pos - 1] and tope[pos] < tope[pos - 1])
    ):
        topd[pos], topd[pos - 1] = topd[pos - 1], topd[pos]
        tope[pos], tope[pos - 1] = tope[pos - 1], tope[pos]
        pos -= 1
    return ntop


@njit(nogil=True, cache=True, error_model="numpy")
def search(X, F, bstart, bdemo, NB, child, starts, ends, block, blen,
           smask, dmask, excl, K, curve, out_demo, out_flat, out_dist, PI, PF, n_cuts,
           order, tau0):  # fmt: skip
    """Per row: the K best demos under the restrictions, demo −1 past the number found
    (fewer demos allowed than K); returns that number per row.

    Rows run in `order` (empty: as given). `tau0` (B,): an upper bound on each row's
    K-th best per-demo nearest-state distance to start the pruning from (inf: none;
    empty: none, and for unrestricted rows after the first in `order`, the bound
    the previous row's answer gives: the K-th largest distance from this row to the
    states nearest that row's κ, each a state of a distinct demo). A bound at or
    above the true one changes nothing that is returned: every block whose box
    bound is within the final τ is visited either way (see phase 1)."""
    XT = X.T
    B = X.shape[0]
    E = starts.size
    n_nodes = child.size
    use_s = smask.shape[0] > 0
    use_d = dmask.shape[0] > 0
    n_ex = excl.shape[1] if excl.shape[0] > 0 else 0
    vd = np.full(E, np.inf)
    vj = np.full(E, -1, np.int64)
    cd = np.empty(E)
    ci = np.empty(E)
    touched = np.empty(E, np.int64)
    stack_d = np.empty(n_nodes)
    stack_i = np.empty(n_nodes, np.int64)
    seen_i = np.empty(n_nodes, np.int64)
    seen_d = np.empty(n_nodes)
    topd = np.empty(K)
    tope = np.empty(K, np.int64)
    found = np.empty(B, np.int64)
    cand_j = np.empty(64, np.int64)
    cand_b = np.empty(64)
    cuts = np.empty(max(n_cuts, 1))
    prep = np.empty(_PREP * PI[HEAD, 0])
    # the distances phase 1 computed, per visited block, reused by the curve phase
    sdist = np.empty(n_nodes * block)
    chain = tau0.size == 0 and not (use_s or use_d or n_ex > 0)
    prev = -1
    for bi in range(B):
        b = order[bi] if order.size > 0 else bi
        nt = 0
        ntop = 0
        n_seen = 0
        tau = np.inf
        if tau0.size > 0:
            tau = tau0[b]
        elif chain and prev >= 0 and found[prev] == K:
            # d(b, Γ_e) ≤ d(b, s) for any state s of demo e: the states nearest the
            # previous row's κ on its K demos bound this row's K-th best
            tau = 0.0
            for k in range(K):
                j = np.int64(np.rint(out_flat[prev, k]))
                tau = max(tau, dist(XT, b, F, j, PI, PF))
        prev = b
        # 1. per-demo nearest states: best first. The pending node of least bound
        # comes off a binary heap and is followed down to a leaf, the nearer child
        # first, the farther one going onto the heap; every node whose bound
        # exceeds τ is skipped, and once the least pending bound does, the search
        # is done. (Depth first opened about 3.5× the leaves on dense data: τ fell
        # late.) Which leaves are visited changes nothing that is returned: every
        # block whose bound is within the final τ is visited either way.
        stack_d[0] = bound(XT, b, NB, 0, PI, PF)
        stack_i[0] = 0
        hs = 1
        while hs > 0:
            lb = stack_d[0]
            node = stack_i[0]
            if lb * _KEEP > tau:
                break
            hs = heap_pop(stack_d, stack_i, hs)
            while child[node] >= 0:  # descend, leaving the farther child for later
                c0 = child[node]
                l0 = bound(XT, b, NB, c0, PI, PF)
                l1 = bound(XT, b, NB, c0 + 1, PI, PF)
                if l1 < l0:
                    c0, l0, l1 = c0 + 1, l1, l0
                    c1 = c0 - 1
                else:
                    c1 = c0 + 1
                if l1 * _KEEP <= tau:
                    hs = heap_push(stack_d, stack_i, hs, l1, c1)
                if l0 * _KEEP > tau:
                    node = -1
                    break
                node = c0
                lb = l0
            if node < 0:
                continue
            i = -1 - child[node]
            e = bdemo[i]
            if use_d and not dmask[b, e]:
                continue
            bs = bstart[i]
            be = min(bs + block, ends[e])
            seen_i[n_seen] = i
            seen_d[n_seen] = lb
            n_seen += 1
            ex = False
            for r in range(n_ex):
                if excl[b, r] >= bs and excl[b, r] < be:
                    ex = True
            for j in range(bs, be):
                if use_s and not smask[b, j]:
                    continue
                if ex:
                    skip = False
                    for r in range(n_ex):
                        if excl[b, r] == j:
                            skip = True
                    if skip:
                        continue
                d = dist(XT, b, F, j, PI, PF)
                sdist[(n_seen - 1) * block + (j - bs)] = d
                if d < vd[e] or (d == vd[e] and j < vj[e]):
                    if vj[e] < 0:
                        touched[nt] = e
                        nt += 1
                    vd[e] = d
                    vj[e] = j
                    ntop = push(topd, tope, ntop, K, e, d)
                    if ntop == K:
                        tau = min(tau, topd[K - 1])
        found[b] = ntop
        for r in range(nt):
            e = touched[r]
            cd[e] = vd[e]
            ci[e] = vj[e]
        # 2. the curve projection: segments whose bound can beat their demo's
        # nearest state and the K-th best (as the exhaustive refinement), in the
        # blocks visited (every block whose bound is below τ was); then solved
        # nearest bound first, until the bound exceeds the K-th best distance on
        # the curves so far (no later segment can enter the K best or move them)
        if curve:
            nc = 0
            for r0 in range(n_seen):
                if seen_d[r0] * _KEEP > tau:
                    continue
                i = seen_i[r0]
                e = bdemo[i]
                bs = bstart[i]
                be = min(bs + block, ends[e])
                for j in range(bs, min(bs + block, ends[e] - 1)):
                    ok = True
                    if use_s and not (smask[b, j] and smask[b, j + 1]):
                        ok = False
                    for r in range(n_ex):
                        if excl[b, r] == j or excl[b, r] == j + 1:
                            ok = False
                    if not ok:
                        continue
                    dj = sdist[r0 * block + (j - bs)]
                    if j + 1 < be:
                        dj1 = sdist[r0 * block + (j + 1 - bs)]
                    else:  # the next block's first state
                        dj1 = dist(XT, b, F, j + 1, PI, PF)
                    # the block's longest segment first (no length to measure), then
                    # this one's: the first is at most the second, bit for bit
                    bnd = 0.5 * (dj + dj1 - blen[i])
                    if not (bnd < vd[e] and bnd <= tau):
                        continue
                    bnd = 0.5 * (dj + dj1 - seglen(F, j, PI, PF))
                    if not (bnd < vd[e] and bnd <= tau):
                        continue
                    box = segbound(XT, b, F, j, PI, PF)  # the segment's own box: tighter when long
                    if not (box * _KEEP < vd[e] and box * _KEEP <= tau):
                        continue
                    if nc == cand_j.size:
                        cand_j = np.concatenate((cand_j, np.empty(nc, np.int64)))
                        cand_b = np.concatenate((cand_b, np.empty(nc)))
                    # insertion by bound (a handful of candidates)
                    key = max(bnd, box) * _KEEP
                    pos = nc
                    while pos > 0 and cand_b[pos - 1] > key:
                        cand_b[pos] = cand_b[pos - 1]
                        cand_j[pos] = cand_j[pos - 1]
                        pos -= 1
                    cand_b[pos] = key
                    cand_j[pos] = j
                    nc += 1
            nk = ntop  # topd/tope hold the K best per-demo nearest states
            for r in range(nc):
                if nk == K and cand_b[r] > topd[K - 1]:
                    break
                j = cand_j[r]
                e = bdemo_of(j, starts)
                # an answer above both demo e's best and (K found) the K-th best
                # changes no output: the solve may stop once it proves that
                limit = cd[e]
                if nk == K:
                    limit = min(limit, topd[K - 1])
                best, best_s = solve(XT, b, F, j, PI, PF, cuts, prep, limit)
                # strictly better, or an equal segment earlier in the demo
                # (the exhaustive pass visits segments in order)
                if best < cd[e] or (best == cd[e] and cd[e] < vd[e] and j + best_s < ci[e]):
                    if best < cd[e]:
                        nk = push(topd, tope, nk, K, e, best)
                    cd[e] = best
                    ci[e] = j + best_s
        # 3. the K best demos (ties to the lower demo index)
        ntop = 0
        for r in range(nt):
            e = touched[r]
            ntop = push(topd, tope, ntop, K, e, cd[e])
        for k in range(K):
            if k < ntop:
                e = tope[k]
                out_demo[b, k] = e
                out_flat[b, k] = ci[e]
                out_dist[b, k] = cd[e]
            else:
                out_demo[b, k] = -1
                out_flat[b, k] = np.nan
                out_dist[b, k] = np.inf
        for r in range(nt):
            e = touched[r]
            vd[e] = np.inf
            vj[e] = -1
    return found


@njit(nogil=True, cache=True, error_model="numpy")
def block_rows(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, smask, dmask, excl, K,
               curve, PI, PF, n_cuts, order, tau0):  # fmt: skip
    """The search with its outputs made inside the compiled call."""
    B = X.shape[0]
    demo = np.empty((B, K), np.int64)
    flat = np.empty((B, K))
    dist_ = np.empty((B, K))
    found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, smask, dmask,
                   excl, K, curve, demo, flat, dist_, PI, PF, n_cuts, order, tau0)  # fmt: skip
    return demo, flat, dist_, found


# -- the composition of the flows ------------------------------------------------------
# λ(du): the schedules' one definition (`gpi.flows.schedule_value`), compiled
schedule = njit(inline="always", cache=True, error_model="numpy")(schedule_value)


@njit(nogil=True, cache=True, error_model="numpy")
def compose(X, demo, flat, dist_, F, A, ends, stop_at_end, unit, beta, weighting, l1, l2,
            weight, point, prog, attr, action, C):  # fmt: skip
    """The compiled twin of `GPIPolicy.flows` and its weighted sum, into the outputs.

    Points interpolate each coordinate along its term's geodesic (linear; a −
    s·wrap(a − b) on angles; slerp on quaternions); the pull is gain·(p − x)
    (−gain·wrap(x − p) on angles, the log map on quaternions) on robot
    coordinates, zero elsewhere and where an action coordinate drives no observed
    one. Slots with demo −1 (fewer demos allowed than K) get weight 0 and zero
    flows. `weighting`: 0 softmax(−β d/unit), 1 inverse distance ∝ 1/(d/unit + ε)
    (`gpi.flows.WEIGHTINGS`). C is `MetricProgram.compose_arrays`."""
    ckind, cperiod, cterm, qptr, qidx, pkind, pcoord, pperiod, gain, qpulled = C
    B, K = demo.shape
    N = F.shape[1]
    n = F.shape[0]
    m = A.shape[1]
    nq = qptr.size - 1
    wa = np.empty(max(nq, 1))
    wb = np.empty(max(nq, 1))
    qs = np.empty(max(nq, 1))
    qr = np.empty(max(nq, 1))
    qm = np.empty(max(nq, 1))
    qg = np.empty(max(nq, 1))
    qc = np.empty(max(nq, 1))
    qv = np.empty(n)
    pull = np.empty(m)
    for b in range(B):
        # w = softmax(−β d/unit); +inf distances (and empty slots) get weight 0
        shift = np.inf
        for k in range(K):
            du = dist_[b, k] / unit
            if np.isfinite(du) and du < shift:
                shift = du
        if not np.isfinite(shift):
            shift = 0.0
        total = 0.0
        for k in range(K):
            du = dist_[b, k] / unit
            if not np.isfinite(du):
                w = 0.0
            elif weighting == 1:
                w = 1.0 / (du + INVERSE_DISTANCE_EPS)
            else:
                w = np.exp(-beta * (du - shift))
            weight[b, k] = w
            total += w
        for k in range(K):
            weight[b, k] = weight[b, k] / total
        for k in range(K):
            if demo[b, k] < 0:
                weight[b, k] = 0.0
                for c in range(point.shape[2]):
                    point[b, k, c] = np.nan
                for c in range(m):
                    prog[b, k, c] = 0.0
                    attr[b, k, c] = 0.0
                continue
            fl = flat[b, k]
            j0 = int(np.floor(fl))
            s = fl - j0
            j1 = min(j0 + 1, N - 1) if s > 0 else j0
            e = demo[b, k]
            # the demo's tangent is zero at its last state when it stops there
            t0 = 0.0 if stop_at_end and j0 == ends[e] - 1 else 1.0
            t1 = 0.0 if stop_at_end and j1 == ends[e] - 1 else 1.0
            for q in range(nq):  # quaternion terms: slerp with sign alignment
                wa[q], wb[q], qs[q] = slerp_weights(F, j0, j1, qptr[q], qptr[q + 1], qidx, 0, s)
            for f in range(n):
                a = np.float64(F[f, j0])
                z = np.float64(F[f, j1])
                if ckind[f] == QUAT:
                    q = cterm[f]
                    p = wa[q] * a + wb[q] * (qs[q] * z)
                elif ckind[f] == ANGLE:
                    p = a - s * wrap(a - z, cperiod[f])
                else:
                    p = a + s * (z - a)
                point[b, k, f] = p
            # quaternion terms an action drives: the log map from x toward p
            for q in range(nq):
                if not qpulled[q]:
                    continue
                c0, c1 = qptr[q], qptr[q + 1]
                dot = 0.0
                for c in range(c0, c1):
                    f = qidx[0, c]
                    dot = X[b, f] * point[b, k, f] if c == c0 else dot + X[b, f] * point[b, k, f]
                qg[q] = -1.0 if dot < 0 else 1.0
                qc[q] = min(abs(dot), 1.0)
                acc = 0.0
                for c in range(c0, c1):
                    f = qidx[0, c]
                    qv[f] = qg[q] * point[b, k, f] - qc[q] * X[b, f]
                    acc = qv[f] ** 2 if c == c0 else acc + qv[f] ** 2
                qm[q] = np.sqrt(acc)
                qr[q] = np.arccos(qc[q])
            du = dist_[b, k] / unit
            lam1 = schedule(l1, du)
            lam2 = schedule(l2, du)
            for i in range(m):
                f = pcoord[i]
                kind = pkind[i]
                g = gain[i]  # pull in state units -> action units
                if kind == PULL_QUAT:
                    q = cterm[f]
                    pull[i] = (qr[q] * qv[f] / qm[q] if qm[q] > 1e-12 else 0.0) * g
                elif kind == PULL_EUCLID:
                    pull[i] = g * (point[b, k, f] - X[b, f])
                elif kind == PULL_ANGLE:
                    pull[i] = -g * wrap(X[b, f] - point[b, k, f], pperiod[i])
                else:
                    pull[i] = 0.0
            for i in range(m):
                prog[b, k, i] = lam1 * ((1.0 - s) * t0 * A[j0, i] + s * t1 * A[j1, i])
                attr[b, k, i] = lam2 * pull[i]
        for i in range(m):
            acc = 0.0
            for k in range(K):
                acc += weight[b, k] * (prog[b, k, i] + attr[b, k, i])
            action[b, i] = acc


@njit(nogil=True, cache=True, error_model="numpy")
def act(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, smask, dmask, excl, K, curve,
        A, stop_at_end, unit, beta, weighting, l1, l2, PI, PF, n_cuts, C, order):  # fmt: skip
    """The search and the composition of its flows in one call (masks as `search`).

    Returns (action, status, demo, flat, dist, weight, point, progression,
    attraction): status 0 every row found K demos, 1 some row found fewer (its
    empty slots compose nothing; the act-only caller goes the general way), 2 X
    holds NaN or inf (nothing else computed)."""
    B, n = X.shape
    m = A.shape[1]
    action = np.empty((B, m))
    demo = np.empty((B, K), np.int64)
    flat = np.empty((B, K))
    dist_ = np.empty((B, K))
    weight = np.empty((B, K))
    point = np.empty((B, K, n))
    prog = np.empty((B, K, m))
    attr = np.empty((B, K, m))
    for b in range(B):
        for c in range(n):
            if not np.isfinite(X[b, c]):
                return action, 2, demo, flat, dist_, weight, point, prog, attr
    found = search(X, F, bstart, bdemo, NB, child, starts, ends, block, blen, smask, dmask,
                   excl, K, curve, demo, flat, dist_, PI, PF, n_cuts, order,
                   np.empty(0))  # fmt: skip
    status = 0
    for b in range(B):
        if found[b] < K:
            status = 1
    compose(X, demo, flat, dist_, F, A, ends, stop_at_end, unit, beta, weighting, l1, l2,
            weight, point, prog, attr, action, C)  # fmt: skip
    return action, status, demo, flat, dist_, weight, point, prog, attr


_announced = False


def announce_compilation() -> None:
    """One line on stderr when numba has no cached machine code for these kernels yet
    (the first use on a machine compiles them once, for every metric)."""
    global _announced
    if _announced or os.environ.get("GPI_QUIET"):
        return
    _announced = True
    try:  # numba's cache index of the largest kernel (a private attribute: best effort)
        index = search._cache._cache_file._index_path
    except AttributeError:
        return
    if not os.path.exists(index):
        print("gpi: compiling the search kernels (once per machine, for every metric; "
              f"cached by numba in {os.path.dirname(index)})", file=sys.stderr)  # fmt: skip
