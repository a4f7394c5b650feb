"""`gpi warmup`: compile every search-kernel specialisation a policy uses, in the
foreground (`make install` runs it), or as the background process that
`backend="auto"` starts on a machine whose numba cache lacks them
(`gpi.search.warmup`)."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from gpi.metrics import Angle, Cosine, Euclidean, Quaternion, StateMetric, Term
from gpi.policy import GPIPolicy
from gpi.search.program import numba_available
from gpi.search.warmup import DEFAULT_SET, KERNEL_SETS, mark_compiled, release_lock

__all__ = ["compile_kernels", "parse_sets"]


def _workloads(kernel_sets):
    """What each set (`KERNEL_SETS`, "backend/precision") compiles: a policy of that
    backend on demo states of that precision, single and batched queries, the
    restrictions (state and demo masks, exclusions) and the composition, under a metric
    with every kernel kind the backend takes."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(3, 4))
    demos = []
    for _ in range(3):
        s = np.cumsum(rng.normal(0, 0.1, (12, 2)), 0)
        a = rng.uniform(-1, 1, (12, 1))
        qs = q[rng.integers(3)] + rng.normal(0, 0.05, (12, 4))
        qs /= np.linalg.norm(qs, axis=1, keepdims=True)
        c = rng.uniform(0.5, 1.0, (12, 2))
        demos.append(np.c_[s, a, qs, c])
    boxed = StateMetric([Term("p", (0, 1), Euclidean()), Term("a", (2,), Angle(), 0.5, "env"),
                         Term("q", (3, 4, 5, 6), Quaternion(), 0.5, "env")], 9)  # fmt: skip
    mixed = StateMetric([Term("p", (0, 1), Euclidean()),
                         Term("c", (7, 8), Cosine(), 0.5, "env")], 9)  # fmt: skip
    metrics = {"blocks": boxed, "brute": mixed}
    for kernel_set in kernel_sets:
        if kernel_set not in KERNEL_SETS:
            raise ValueError(f"warmup: expected kernel sets among {KERNEL_SETS}, "
                             f"got {kernel_set!r}")  # fmt: skip
        backend, precision = kernel_set.split("/")
        yield kernel_set, GPIPolicy(
            k=2, backend=backend, precision=precision, metric=metrics[backend], actuated=[0, 1]
        ), demos


def compile_kernels(progress: bool = True, kernel_sets=(DEFAULT_SET,)) -> float:
    """Compile (or load from numba's cache) the kernel sets named (default: the one the
    default policy uses, blocks on float32 states; `KERNEL_SETS` all of them); the
    seconds it took. Each set is marked compiled once done (`kernels_cached`)."""
    if not numba_available():
        raise ValueError("warmup: numba is not installed (the numpy path needs no compile)")
    t0 = time.perf_counter()
    work = list(_workloads(kernel_sets))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(work), desc="compiling the search kernels", unit="set")
    for kernel_set, policy, demos in work:
        policy.fit(demos)
        X = np.stack([d[3] for d in demos])
        policy.act(X[0])
        policy.act_batch(X)
        policy.explain(X[0])
        N, E = policy.demos_.n_states, policy.demos_.n_episodes
        policy.query(X, state_mask=np.ones((3, N), bool))
        policy.query(X, demo_mask=np.ones((3, E), bool), exclude=np.full((3, 2), -1))
        mark_compiled(kernel_set)
        if bar is not None:
            bar.set_postfix_str(kernel_set)
            bar.update(1)
    if bar is not None:
        bar.close()
    return time.perf_counter() - t0


def parse_sets(argv: list[str]) -> tuple[str, ...]:
    """`--all` or `--set SET` (repeatable) from `python -m gpi.warmup`'s arguments."""
    if "--all" in argv:
        return KERNEL_SETS
    sets = tuple(argv[i + 1] for i, a in enumerate(argv[:-1]) if a == "--set")
    return sets or (DEFAULT_SET,)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quiet = "--quiet" in argv
    try:
        seconds = compile_kernels(progress=not quiet, kernel_sets=parse_sets(argv))
    finally:
        if os.environ.get("GPI_WARMUP_CHILD"):
            release_lock()
    if not quiet:
        print(f"search kernels ready ({seconds:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
