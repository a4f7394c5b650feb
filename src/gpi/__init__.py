"""gpi: Geometry-aware Policy Imitation (Li et al., ICLR 2026).

Demonstrations are curves in state space; each gives a distance field and
two flows (progression along it, attraction onto it); the policy composes
the flows of the K nearest demos with softmax(−β d) weights. No training.

    >>> from gpi import GPIPolicy
    >>> policy = GPIPolicy(k=3, beta=1.0, lambda1=1.0, lambda2=0.5).fit(list_of_state_arrays)
    >>> u = policy.act(x)

Your own robot: a task declaration (`TaskSpec`, TOML) fitted on a dataset, then the
one GPI controller with its frame and runtime:

    >>> spec = gpi.TaskSpec.from_toml("my_robot.toml")
    >>> gpi.save_declared("policy.npz", gpi.fit_from_data("my_dataset/", spec=spec))
    >>> controller = gpi.load("policy.npz", n_envs=8)
    >>> controller.reset(seed=0); action = controller.act(observations)
"""

from importlib import metadata as _metadata

from gpi.control import GPIController, GPIParams
from gpi.declared import load, save_declared
from gpi.demos import DemoError, Demos
from gpi.fit import fit_from_data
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
from gpi.spec import SpecError, TaskSpec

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
    "GPIController",
    "GPIParams",
    "GPIPolicy",
    "GPIRuntime",
    "Metric",
    "NotFittedError",
    "Quaternion",
    "Query",
    "RuntimeOptions",
    "Schedule",
    "SpecError",
    "StateMetric",
    "TaskSpec",
    "Term",
    "__version__",
    "fit_from_data",
    "load",
    "save_declared",
]
