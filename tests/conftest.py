import numpy as np
import pytest

# numba's cache of the compiled kernels is its default one, beside the kernels'
# sources: what `make install`'s `gpi warmup` compiled serves the tests too (the
# kernels compile once per machine, for every metric; a temp folder here made a fresh
# clone's tests compile them again). NUMBA_CACHE_DIR, where set, still wins.


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def arc_demo(n: int = 120) -> np.ndarray:
    """A gently curved demo (quarter of a big circle), sampled densely."""
    t = np.linspace(0.0, np.pi / 2, n)
    return np.stack([3.0 * np.sin(t), 3.0 * (1 - np.cos(t))], axis=1)


from pathlib import Path  # noqa: E402

SHARED_PUSHT = Path(__file__).resolve().parents[2] / "shared" / "data" / "pusht"
SHARED_ZARR = SHARED_PUSHT / "pusht_cchi_v7_replay.zarr"


@pytest.fixture
def shared_zarr():
    if not SHARED_ZARR.is_dir():
        pytest.skip(f"{SHARED_ZARR} not present (CI has ../shared beside the clone)")
    return SHARED_ZARR


class FakeClock:
    """A perf_counter under which the i-th timed call (reads 2i and 2i + 1) lasts
    exactly 4i + 1 µs: what a bench reports can be computed."""

    def __init__(self):
        self.reads = 0

    def perf_counter(self) -> float:
        self.reads += 1
        return (self.reads - 1) ** 2 * 1e-6


def npz_keys(spec, **changes):
    """A declaration read from gpi's episode files instead (its state keys
    "observations", its action key "actions", and array observations standing for
    them), with `changes` (`TaskSpec.replace`'s)."""
    return spec.replace(
        state=[{**p.to_dict(), "key": "observations"} for p in spec.state],
        action={**spec.action.to_dict(), "key": "actions"},
        env={**spec.env.to_dict(), "array_key": "observations"},
        **changes,
    )
