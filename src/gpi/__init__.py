"""gpi: Geometry-aware Policy Imitation (Li et al., ICLR 2026).

Demonstrations are curves in state space; each gives a distance field and
two flows (progression along it, attraction onto it); the policy composes
the flows of the K nearest demos with softmax(−β d) weights. No training.

    >>> from gpi import GPIPolicy
    >>> policy = GPIPolicy(k=3, beta=1.0, lambda1=1.0, lambda2=0.5).fit(list_of_state_arrays)
    >>> u = policy.act(x)
"""

from importlib import metadata as _metadata

from gpi.demos import DemoError, Demos
from gpi.flows import Constant, Exponential, Schedule
from gpi.metrics import (
    Angle,
    AxialAngle,
    Cosine,
    Euclidean,
    Metric,
    Quaternion,
    StateMetric,
    Term,
)
from gpi.policy import GPIPolicy, NotFittedError, Query
from gpi.runtime import GPIRuntime, RuntimeOptions

try:  # one version source: the installed distribution's metadata (pyproject.toml)
    __version__ = _metadata.version("gpi-imitation")
except _metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"

__all__ = [
    "Angle",
    "AxialAngle",
    "Constant",
    "Cosine",
    "DemoError",
    "Demos",
    "Euclidean",
    "Exponential",
    "GPIPolicy",
    "GPIRuntime",
    "Metric",
    "NotFittedError",
    "Quaternion",
    "Query",
    "RuntimeOptions",
    "Schedule",
    "StateMetric",
    "Term",
    "__version__",
]
