import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(0)


def arc_demo(n: int = 120) -> np.ndarray:
    """A gently curved demo (quarter of a big circle), sampled densely."""
    t = np.linspace(0.0, np.pi / 2, n)
    return np.stack([3.0 * np.sin(t), 3.0 * (1 - np.cos(t))], axis=1)
