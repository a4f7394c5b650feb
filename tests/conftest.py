import os
import tempfile

import numpy as np
import pytest

# Compiled kernels of this run go to a folder of its own (the tests write nothing
# outside temp dirs); set GPI_KERNEL_DIR to reuse a cache between runs.
os.environ.setdefault("GPI_KERNEL_DIR", tempfile.mkdtemp(prefix="gpi-test-kernels-"))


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
