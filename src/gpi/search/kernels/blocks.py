"""The branch and bound over the block tree ("blocks"): the K best demos of each query."""

from __future__ import annotations

import numpy as np
from numba import njit

from gpi.search.kernels.bounds import _KEEP, bound, segbound
from gpi.search.kernels.curve import _PREP, solve
from gpi.search.kernels.distance import dist, dist_call, seglen
from gpi.search.program import HEAD

__all__ = ["bdemo_of", "block_lengths", "block_rows", "heap_pop", "heap_push", "push", "search"]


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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def _nearest_states(XT, b, F, bstart, bdemo, NB, child, ends, block, smask, dmask, excl,
                    use_s, use_d, n_ex, K, PI, PF, tau, vd, vj, touched, topd, tope,
                    stack_d, stack_i, seen_i, seen_d, sdist):  # fmt: skip
    """Phase 1 for row b: per-demo nearest states, best first. The pending node of
    least bound comes off a binary heap and is followed down to a leaf, the nearer
    child first, the farther one going onto the heap; every node whose bound exceeds
    τ is skipped, and once the least pending bound does, the search is done. (Depth
    first opened about 3.5× the leaves on dense data: τ fell late.) Which leaves are
    visited changes nothing that is returned: every block whose bound is within the
    final τ is visited either way. Fills vd/vj (and `touched`), the K best in
    topd/tope, the visited blocks in seen_i/seen_d and their states' distances in
    sdist; returns (demos touched, K best found, blocks seen, τ)."""
    nt = 0
    ntop = np.int64(0)  # typed, not Literal[int](0): one compile of push
    n_seen = 0
    # one call site of the inlined bound (numba types an inlined helper again at each
    # site: compile time), the children's; the root starts at 0, a bound of any node
    stack_d[0] = 0.0
    stack_i[0] = 0
    hs = np.int64(1)
    l0 = l1 = 0.0
    while hs > 0:
        lb = stack_d[0]
        node = stack_i[0]
        if lb * _KEEP > tau:
            break
        hs = heap_pop(stack_d, stack_i, hs)
        while child[node] >= 0:  # descend, leaving the farther child for later
            c0 = child[node]
            for t in range(2):
                lt = bound(XT, b, NB, c0 + t, PI, PF)
                if t == 0:
                    l0 = lt
                else:
                    l1 = lt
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
        e = np.int64(bdemo[i])  # as the other sites' demos (one push)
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
    return nt, ntop, n_seen, tau


@njit(cache=True, error_model="numpy")
def _curve_candidates(XT, b, F, bstart, bdemo, ends, block, blen, smask, excl, use_s, n_ex,
                      PI, PF, tau, vd, seen_i, seen_d, n_seen, sdist, cand_j, cand_b):  # fmt: skip
    """Phase 2's candidates for row b: the segments of the visited blocks whose bound
    can beat their demo's nearest state and the K-th best (as the exhaustive
    refinement), in order of bound; returns (count, cand_j, cand_b) (the buffers
    grow as needed)."""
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
                dj1 = dist_call(XT, b, F, j + 1, PI, PF)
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
    return nc, cand_j, cand_b


@njit(cache=True, error_model="numpy")
def _solve_candidates(XT, b, F, starts, K, PI, PF, nc, cand_j, cand_b, ntop, topd, tope, vd,
                      cd, ci, cuts, prep):  # fmt: skip
    """Phase 2's solves for row b: the candidates nearest bound first, until the bound
    exceeds the K-th best distance on the curves so far (no later segment can enter
    the K best or move them); updates cd/ci (each demo's best on its curve)."""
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
    bound is within the final τ is visited either way (`_nearest_states`).

    Per row: 1. the per-demo nearest states (`_nearest_states`); 2. the curve
    projection (`_curve_candidates`, `_solve_candidates`); 3. the K best demos."""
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
        tau = np.inf
        if tau0.size > 0:
            tau = tau0[b]
        elif chain and prev >= 0 and found[prev] == K:
            # d(b, Γ_e) ≤ d(b, s) for any state s of demo e: the states nearest the
            # previous row's κ on its K demos bound this row's K-th best
            tau = 0.0
            for k in range(K):
                j = np.int64(np.rint(out_flat[prev, k]))
                tau = max(tau, dist_call(XT, b, F, j, PI, PF))
        prev = b
        # 1. per-demo nearest states
        nt, ntop, n_seen, tau = _nearest_states(
            XT, b, F, bstart, bdemo, NB, child, ends, block, smask, dmask, excl, use_s, use_d,
            n_ex, K, PI, PF, tau, vd, vj, touched, topd, tope, stack_d, stack_i, seen_i,
            seen_d, sdist)  # fmt: skip
        found[b] = ntop
        for r in range(nt):
            e = touched[r]
            cd[e] = vd[e]
            ci[e] = vj[e]
        # 2. the curve projection, in the blocks visited (every block whose bound is
        # below τ was)
        if curve:
            nc, cand_j, cand_b = _curve_candidates(
                XT, b, F, bstart, bdemo, ends, block, blen, smask, excl, use_s, n_ex, PI, PF,
                tau, vd, seen_i, seen_d, n_seen, sdist, cand_j, cand_b)  # fmt: skip
            _solve_candidates(XT, b, F, starts, K, PI, PF, nc, cand_j, cand_b, ntop, topd,
                              tope, vd, cd, ci, cuts, prep)  # fmt: skip
        # 3. the K best demos (ties to the lower demo index)
        ntop = np.int64(0)  # typed, not Literal[int](0): one compile of push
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
