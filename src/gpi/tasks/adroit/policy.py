"""GPI on the Adroit hand: the actuated joints in the observation, the config and the
per-task presets, and `AdroitGPI` (fit on demonstrations, act on observations)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gpi.control import GPIController, GPIParams, TaskConfig
from gpi.data.types import DemoSet
from gpi.declared import DeclaredAdapter, Layout
from gpi.metrics import Euclidean, StateMetric, Term
from gpi.policy import GPIPolicy
from gpi.spec import TaskSpec, shipped_declaration
from gpi.tasks.adroit.env import _check_task, action_ranges
from gpi.tasks.adroit.generate import adroit_task_of

__all__ = [
    "ADROIT_JOINTS",
    "ADROIT_PRESETS",
    "AdroitConfig",
    "AdroitGPI",
    "adroit_adapter",
    "adroit_config_of_declaration",
    "adroit_declaration",
]

# The observation coordinate of each actuator's joint, actuator by actuator, read off the
# envs' `_get_obs` (gymnasium-robotics 1.4, adroit_*.py) and the models' actuator → joint
# → qpos address (tests check them against the MuJoCo model):
#   door:     obs = [qpos[1:-2], latch, door hinge, palm, handle, palm − handle, open];
#             actuator 0 (A_ARTz, the arm's slide, qpos[0]) is not observed: None.
#   hammer:   obs = [qp[:-6], ...]; the 26 actuated joints are obs 0..25 (obs 26 is the
#             nail's slide, not actuated).
#   pen:      obs = [qpos[:-6], ...]; 24 actuated joints, obs 0..23.
#   relocate: obs = [qpos[:-6], ...]; 30 actuated joints, obs 0..29.
ADROIT_JOINTS: dict[str, list[int | None]] = {
    "door": [None, *range(27)],
    "hammer": list(range(26)),
    "pen": list(range(24)),
    "relocate": list(range(30)),
}


def _adroit_gpi() -> GPIParams:
    return GPIParams(k=1, beta=1.0, lambda1=1.0, lambda2=0.5, projection="sample")


@dataclass(frozen=True)
class AdroitConfig(TaskConfig):
    """GPI on the full observation, standardised on the demos.

    d(x, y) = ‖z_J(x) − z_J(y)‖ + object_weight · ‖z_O(x) − z_O(y)‖ with z the
    standardised observation, J the actuated joints (robot term: attraction acts
    there) and O the rest (object, target, palm: it only ranks demos). The action is
    λ1 · (the demo's joint-target command at κ) + λ2 · (q_κ − q) / half-range, the
    attraction toward the nearest demo state's joints in action units, summed
    over the K nearest demos with w = softmax(−β d), then clipped to [−1, 1].
    `gpi`: GPI's parameters (the runtime's `suppress_steps`: the paper's
    suppression, appendix C: the demo states used in the last M queries are
    left out, so a stalled κ must move on; 0: off, a pure policy).
    """

    object_weight: float = 1.0
    gpi: GPIParams = field(default_factory=_adroit_gpi)


def adroit_declaration(task: str) -> TaskSpec:
    """The task's declaration (`<task>.toml` of this package), read once."""
    _check_task(task)
    return shipped_declaration("gpi.tasks.adroit", f"{task}.toml")


def adroit_config_of_declaration(spec: TaskSpec) -> AdroitConfig:
    """The Adroit config a task's declaration says: GPI's parameters and the weight of
    its second metric term (the object's, against the hand's joints)."""
    if len(spec.metric) != 2 or spec.metric[0].weight != 1.0:
        raise ValueError(f"{spec.name}: an Adroit declaration weighs the hand (1) and "
                         f"the object, got {[t.to_dict() for t in spec.metric]}")  # fmt: skip
    return AdroitConfig(object_weight=spec.metric[1].weight, gpi=spec.gpi)


# Per-task settings, as each task's declaration holds them: chosen on tune seeds
# 2000000+ with 1,000 demos (never on evaluation seeds); docs/sweeps/adroit_tune.md
# lists what was tried. Hammer and Pen: the defaults (K = 1 reached 100 / 96%; K = 5
# lost Pen episodes, 90%). Relocate: K = 1 reached 70–80%, K = 5 with a soft β = 0.3
# and λ2 = 0.2 reached 100%. Door: the same K = 5 setting, 0 failures in 550 tune
# episodes against 3 for K = 1.
ADROIT_PRESETS: dict[str, AdroitConfig] = {
    task: adroit_config_of_declaration(adroit_declaration(task)) for task in ADROIT_JOINTS
}


def adroit_adapter(task: str, mean: np.ndarray, scale: np.ndarray) -> DeclaredAdapter:
    """The task's declaration as the controller's adapter: observations standardised on
    the demos (mean, scale) in, actions clipped to the env's [−1, 1] out."""
    spec = adroit_declaration(task)
    return DeclaredAdapter(spec, Layout.indexed(spec), standard=(mean, scale))


class AdroitGPI(GPIController):
    """GPI for one Adroit task: `fit(demos)` (a DemoSet of the task's episodes), then
    `act(obs)` → action in [−1, 1] (GPI's controller with the task's declaration as its
    adapter, `adroit_adapter`)."""

    def __init__(self, task: str, config: AdroitConfig | None = None):
        super().__init__()
        _check_task(task)
        self.task = task
        self.config = config or ADROIT_PRESETS[task]

    def _policy(self, n: int, scale: np.ndarray) -> GPIPolicy:
        cfg, joints = self.config, ADROIT_JOINTS[self.task]
        observed = [j for j in joints if j is not None]
        rest = [i for i in range(n) if i not in set(observed)]
        metric = StateMetric(
            [
                Term("joints", tuple(observed), Euclidean()),
                Term("object", tuple(rest), Euclidean(), weight=cfg.object_weight, role="env"),
            ],
            n,
        )
        _, half = action_ranges(self.task)
        # a pull Δz on joint j is Δq = σ_j Δz in radians, Δq / half-range in action units
        gain = [0.0 if j is None else float(scale[j] / half[a]) for a, j in enumerate(joints)]
        return cfg.gpi.policy(
            metric,
            joints,
            attraction_gain=gain,
            # actions are absolute joint targets: at a demo's end, hold its last command
            stop_at_end=False,
            # joint targets, not displacements of the state: no λ2 < 2 bound applies
            check_stability=False,
        )

    def fit(self, demos: DemoSet) -> AdroitGPI:
        task = adroit_task_of(demos)
        if task != self.task:
            raise ValueError(f"demos: {task!r} demonstrations for a {self.task!r} policy")
        obs = np.concatenate(demos.observations)
        n, m = obs.shape[1], len(ADROIT_JOINTS[self.task])
        if demos.actions[0].shape[1] != m:
            raise ValueError(f"demos: actions have {demos.actions[0].shape[1]} dims, {m} expected")
        self.mean_ = obs.mean(axis=0)
        std = obs.std(axis=0)
        # constant coordinates (a fixed target) carry no information: leave them unscaled
        self.scale_ = np.where(std > 1e-6, std, 1.0)
        self.policy_ = self._policy(n, self.scale_).fit(
            [(o - self.mean_) / self.scale_ for o in demos.observations],
            # the env clips actions to [−1, 1]: the clipped command is what it executed
            [np.clip(a, -1.0, 1.0) for a in demos.actions],
        )
        self.n_demos_ = len(demos.observations)
        self._bind()
        return self

    def _bind(self) -> None:
        adapter = adroit_adapter(self.task, self.mean_, self.scale_)
        self.bind(self.policy_, adapter, self.config.gpi.runtime)

    def standardise(self, obs: np.ndarray) -> np.ndarray:
        return self.adapter_.features(obs)

    @property
    def nbytes(self) -> int:
        return int(self.policy_.nbytes + self.mean_.nbytes + self.scale_.nbytes)

    def to_dict(self) -> dict:
        return {"name": "gpi", "adroit_task": self.task, **self.config.to_dict()}

    def save(self, path) -> None:
        """One .npz (no pickle): the GPI policy, with the standardisation as metadata."""
        meta = {
            "adroit": {
                "task": self.task,
                "config": self.config.to_dict(),
                "mean": self.mean_.tolist(),
                "scale": self.scale_.tolist(),
                "n_demos": self.n_demos_,
            }
        }
        self.policy_.save(path, metadata=meta)

    @classmethod
    def load(cls, path) -> AdroitGPI:
        policy = GPIPolicy.load(path)
        meta = policy.metadata_.get("adroit")
        if meta is None:
            raise ValueError(f"{path}: a GPI policy, but not an Adroit one (no 'adroit' metadata)")
        self = cls(meta["task"], AdroitConfig.from_dict(meta["config"]))
        self.mean_ = np.asarray(meta["mean"], np.float64)
        self.scale_ = np.asarray(meta["scale"], np.float64)
        self.n_demos_ = int(meta["n_demos"])
        self.policy_ = policy
        self._bind()
        return self
