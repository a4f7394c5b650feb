"""The compiled kernels' one-time compile, out of the user's way.

numba compiles the search kernels the first time a machine uses them (the default
set about 30 s on two cores) and caches the machine code on disk. A kernel set
is what one backend compiles for one precision of the demo states
(`KERNEL_SETS`; the default policy uses "blocks/float32"). `backend="auto"` does not
wait for it (except under an evaluation, `wait_for_kernels`: its episodes are then
the compiled kernels' on every machine): while the set a policy would use is not in
the cache, the policy is fitted on the numpy path (the same answers to rounding: the fused compiled
composition sums in its own order, 1e-16 relative; 10–20× slower per act) and
that set compiles once in a background process (`compile_in_background`, which
runs `python -m gpi.warmup --set SET`); policies fitted after it finishes take
the compiled kernels. `gpi warmup` (run by `make install`) compiles in the
foreground with a progress bar (`gpi.warmup.compile_kernels`), the default set
unless told others; each set is marked compiled from the present sources.

Measured (this 2-core machine): the numpy path costs 0.15–0.6 ms per act at
250–25,750 states against 0.012–0.11 ms compiled, so there is no demo-set size
where it is within 2× of the compiled kernels; "auto" takes them whenever they are
compiled, and numpy only while they are not.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gpi.io import atomic_write_bytes

__all__ = [
    "DEFAULT_SET",
    "KERNEL_SETS",
    "compile_in_background",
    "kernels_cached",
    "kernel_set_of",
    "mark_compiled",
    "release_lock",
    "stop_background_compile",
    "wait_for_kernels",
]

# the kernels each compiled backend calls (their cache index files say "compiled")
_ENTRY_POINTS = {
    "blocks": ("search", "block_rows", "block_lengths", "act", "query", "compose"),
    "brute": ("nearest", "rows", "compose"),
}
# a set: what one backend compiles for one storage precision of the demo states (the
# kernels' one float type per signature); the default policy uses the first
KERNEL_SETS = ("blocks/float32", "blocks/float64", "brute/float32", "brute/float64")
DEFAULT_SET = KERNEL_SETS[0]
_UID = os.getuid() if hasattr(os, "getuid") else 0
_LOCK = Path(tempfile.gettempdir()) / f"gpi-warmup-{_UID}.lock"
_started: set = set()


def kernel_set_of(backend: str, dtype) -> str:
    """The kernel set a compiled backend uses on demo states of `dtype`."""
    return f"{backend}/{'float64' if str(dtype) == 'float64' else 'float32'}"


def _marker(kernel_set: str) -> Path | None:
    """Where `gpi warmup` marks `kernel_set` compiled: numba's cache folder for the
    kernels, whose entries and marks the kernel package drops when any of its sources
    changed (`gpi.search.kernels`); None where the folder is not found."""
    from gpi.search import kernels  # numba: an optional dependency

    folder = kernels.cache_folder()
    return None if folder is None else Path(folder) / f"gpi-{kernel_set.replace('/', '-')}.compiled"


def kernels_cached(kernel_set: str = DEFAULT_SET) -> bool:
    """Whether numba's cache holds machine code for `kernel_set` (`KERNEL_SETS`): its
    entry points' cache index files exist and `gpi warmup` marked the set compiled since
    the kernels' sources last changed (best effort: numba's private cache attributes;
    False where they are not found)."""
    from gpi.search import kernels  # numba: an optional dependency

    marker = _marker(kernel_set)
    if marker is None:
        return False
    for name in _ENTRY_POINTS[kernel_set.split("/")[0]]:
        try:
            index = getattr(kernels, name)._cache._cache_file._index_path
        except AttributeError:
            return False
        if not os.path.exists(index):
            return False
    return marker.exists()


def mark_compiled(kernel_set: str) -> None:
    """Record that `kernel_set` is compiled (after a warmup)."""
    marker = _marker(kernel_set)
    if marker is None:
        return
    try:
        atomic_write_bytes(marker, lambda f: f.write(b"compiled\n"))
    except OSError:  # a read-only cache: the next process checks again
        pass


def _running() -> bool:
    """A background compile started by any process of this user is still running."""
    try:
        pid = int(_LOCK.read_text().strip() or 0)
    except (OSError, ValueError):
        return False
    try:
        os.kill(pid, 0)
    except (OSError, ProcessLookupError):
        return False
    return True


def compile_in_background(kernel_set: str = DEFAULT_SET) -> bool:
    """Start `python -m gpi.warmup --set SET` detached, once per set (a lock file names
    it while it runs; one compile at a time); True when a compile is now running."""
    if kernel_set in _started or _running():
        return True
    _started.add(kernel_set)
    env = {**os.environ, "GPI_QUIET": "1", "GPI_WARMUP_CHILD": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gpi.warmup", "--quiet", "--set", kernel_set],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # not stopped with the caller's Ctrl-C
        env=env,
    )
    try:
        _LOCK.write_text(str(proc.pid))
    except OSError:
        pass
    return True


def wait_for_kernels(kernel_set: str = DEFAULT_SET, poll: float = 0.5) -> None:
    """Block until `kernel_set` is compiled: its background compile started (after any
    other set's that is running: one at a time) and waited for. Where that compile ends
    without marking the set (a cache it cannot write, or a failure), the caller's own
    process compiles the kernels at their first call instead (numba's in-process
    compile: the same machine code, and any error raised there, in the open)."""
    if kernels_cached(kernel_set):
        return
    if not os.environ.get("GPI_QUIET"):
        print(f"gpi: compiling the search kernels ({kernel_set}) once on this machine (about "
              "half a minute); an evaluation waits for them, so that its answers are the "
              "compiled kernels' (`gpi warmup` compiles them ahead)", file=sys.stderr)  # fmt: skip
    ours = False
    while not kernels_cached(kernel_set):
        if not _running():
            if ours:
                if not os.environ.get("GPI_QUIET"):
                    print(f"gpi: the background compile of {kernel_set} ended without "
                          "marking its kernels; they compile in this process instead "
                          f"(`gpi warmup --set {kernel_set}` shows why)",
                          file=sys.stderr)  # fmt: skip
                return
            compile_in_background(kernel_set)
            ours = True
        time.sleep(poll)


def release_lock() -> None:
    """The background compile's lock removed by the process it names (at its end)."""
    try:
        if _LOCK.read_text().strip() == str(os.getpid()):
            _LOCK.unlink()
    except OSError:
        pass


def stop_background_compile() -> None:
    """End a running background compile (its whole process group) and its lock (the
    benchmark measures the first act on an empty cache, then stops what that started)."""
    if not _running():
        return
    try:
        pid = int(_LOCK.read_text().strip())
        os.killpg(pid, signal.SIGTERM)
    except (OSError, ValueError, ProcessLookupError):
        pass
    try:
        _LOCK.unlink()
    except OSError:
        pass
