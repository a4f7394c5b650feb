"""The compiled kernels' one-time compile, out of the user's way.

numba compiles the search kernels the first time a machine uses them (about 45 s
on two cores) and caches the machine code on disk. `backend="auto"` never waits
for it: while the kernels are not in the cache, a policy is fitted on the numpy
path (the same answers to rounding: the fused compiled composition sums in its
own order, 1e-16 relative; 10–20× slower per act) and the compile runs once in a background process
(`compile_in_background`, which runs `python -m gpi.warmup`); policies fitted
after it finishes take the compiled kernels. `gpi warmup` (run by `make install`)
compiles in the foreground with a progress bar (`gpi.warmup.compile_kernels`).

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
from pathlib import Path

__all__ = ["compile_in_background", "kernels_cached", "release_lock", "stop_background_compile"]

# the kernels every compiled index calls (their cache index files say "compiled")
_ENTRY_POINTS = ("search", "block_rows", "nearest", "rows", "compose", "act")
_UID = os.getuid() if hasattr(os, "getuid") else 0
_LOCK = Path(tempfile.gettempdir()) / f"gpi-warmup-{_UID}.lock"
_started = False


def kernels_cached() -> bool:
    """Whether numba's cache holds machine code for every entry point (best effort:
    numba's private cache attributes; False where they are not found)."""
    from gpi.search import kernels  # numba: an optional dependency

    for name in _ENTRY_POINTS:
        fn = getattr(kernels, name, None)
        try:
            index = fn._cache._cache_file._index_path
        except AttributeError:
            return False
        if not os.path.exists(index):
            return False
    return True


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


def compile_in_background() -> bool:
    """Start `python -m gpi.warmup` detached, once (a lock file names it while
    it runs); True when a compile is now running."""
    global _started
    if _started or _running():
        return True
    _started = True
    env = {**os.environ, "GPI_QUIET": "1", "GPI_WARMUP_CHILD": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "gpi.warmup", "--quiet"],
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
