"""GPI on ALOHA's 14 joints (the state policy: privileged object poses as environment terms).

State x = [qpos (14: each arm's 6 joints in rad, its gripper 0 closed … 1 open),
env_state (7 per object: position in m, wxyz quaternion)]: 21 dims for
transfer-cube, 28 for insertion.

Metric (`aloha_metric`): the robot part is the joints (Euclidean, rad) and the
grippers (× `grip_weight` rad per unit); the objects' positions (× `object_weight`
rad per m) and orientations (quaternion geodesic × `object_rot_weight`) are
environment terms: they rank demos, attraction never acts on them.

The env takes absolute joint targets. GPI's velocity form on the joints: the
progression at κ is the demo's command offset u(κ) = a_κ − q_κ (where the demo's
target led its joints), the attraction is the pull onto the curve q_κ − q, and
the env command is q + Σ_K w [λ1 u(κ) + λ2 (q_κ − q)]. With λ1 = λ2 = 1 (the
paper's ALOHA setting) and K = 1 that is the demo's own target a_κ: position
control makes the two terms add up to following the nearest demo's next target,
and K > 1 blends the neighbours' targets. Horizon H (the paper: 100) runs
through `GPIRuntime`: after a query, H − 1 more steps follow the same demos with
κ advanced one sample per step, the attraction evaluated at each new observation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from gpi.tasks.aloha.env import check_task

__all__ = ["ALOHA_PRESETS", "AlohaConfig", "AlohaGPI", "aloha_metric", "with_overrides"]

N_JOINTS = 14
GRIPPERS = (6, 13)
N_OBJECTS = {"transfer-cube": 1, "insertion": 2}


@dataclass(frozen=True)
class AlohaConfig:
    """GPI's parameters on ALOHA (distances in rad of joint motion)."""

    k: int = 1
    beta: float = 1.0  # in 1 / (median step between consecutive demo states)
    lambda1: float = 1.0
    lambda2: float = 1.0
    horizon: int = 1
    grip_weight: float = 1.0  # rad per unit of normalised gripper opening
    object_weight: float = 10.0  # rad per m of object position
    object_rot_weight: float = 0.1  # rad per rad of object rotation

    def __post_init__(self):
        if self.k < 1:
            raise ValueError(f"k: expected >= 1, got {self.k}")
        if isinstance(self.horizon, bool) or int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon: expected an integer >= 1, got {self.horizon!r}")

    def to_dict(self) -> dict:
        return asdict(self)


# chosen on the ALOHA `tune` seeds only, every run in docs/sweeps/aloha_<task>_tune.md.
# transfer-cube (50 tune seeds): H = 1 / 10 / 100: 32 / 60 / 84%; K = 3 and the
# object weight 3 tied at 84%, 30 tied with a higher reward (0.910 against 0.905),
# λ2 = 0.5 lost (74%). insertion (50 tune seeds): H = 1 / 10 / 100: 10 / 28 / 32%;
# K = 3 tied; λ2 = 0.5: 40%; then the object weight 3: 42% (30: 38%)
ALOHA_PRESETS: dict[str, AlohaConfig] = {
    "transfer-cube": AlohaConfig(horizon=100, object_weight=30.0),
    "insertion": AlohaConfig(horizon=100, lambda2=0.5, object_weight=3.0),
}


def with_overrides(task: str, overrides: dict | None) -> AlohaConfig:
    """The task's preset with the given fields changed."""
    check_task(task)
    return replace(ALOHA_PRESETS[task], **(overrides or {}))


def aloha_metric(task: str, cfg: AlohaConfig):
    """The StateMetric over [qpos (14), env_state (7 per object)] of `task`."""
    from gpi.metrics import Euclidean, Quaternion, StateMetric, Term

    check_task(task)
    arms = tuple(i for i in range(N_JOINTS) if i not in GRIPPERS)
    terms = [
        Term("joints", arms, Euclidean()),
        Term("grippers", GRIPPERS, Euclidean(), weight=cfg.grip_weight),
    ]
    for j in range(N_OBJECTS[task]):
        o = N_JOINTS + 7 * j
        terms.append(Term(f"object{j}_pos", (o, o + 1, o + 2), Euclidean(),
                          weight=cfg.object_weight, role="env"))  # fmt: skip
        terms.append(Term(f"object{j}_quat", (o + 3, o + 4, o + 5, o + 6), Quaternion(),
                          weight=cfg.object_rot_weight, role="env"))  # fmt: skip
    return StateMetric(terms, N_JOINTS + 7 * N_OBJECTS[task])


class AlohaGPI:
    """GPI for one ALOHA task: `fit(DemoSet)` (states [qpos, env_state], absolute
    joint-target actions), `act(x)` → the env's 14 joint targets."""

    def __init__(self, task: str, config: AlohaConfig | None = None):
        check_task(task)
        self.task = task
        self.config = config or ALOHA_PRESETS[task]

    def fit(self, demos) -> AlohaGPI:
        from gpi.policy import GPIPolicy

        cfg = self.config
        dim = N_JOINTS + 7 * N_OBJECTS[self.task]
        states = [np.asarray(o, np.float64) for o in demos.observations]
        if states[0].shape[1] != dim:
            raise ValueError(f"demos: {states[0].shape[1]}-D states, {self.task} needs {dim} "
                             "([qpos 14, env_state 7 per object])")  # fmt: skip
        offsets = [
            np.asarray(a, np.float64) - s[:, :N_JOINTS] for s, a in zip(states, demos.actions)
        ]
        self.policy_ = GPIPolicy(
            k=cfg.k, beta=cfg.beta, lambda1=cfg.lambda1, lambda2=cfg.lambda2,
            metric=aloha_metric(self.task, cfg), actuated=list(range(N_JOINTS)),
            projection="sample",
        ).fit(states, offsets)  # fmt: skip
        self.n_demos_ = len(states)
        self.reset()
        return self

    def reset(self, seed=None, env_ids=None) -> None:
        from gpi.runtime import GPIRuntime, RuntimeOptions

        self._runtime = GPIRuntime(self.policy_, RuntimeOptions(horizon=int(self.config.horizon)))
        self._runtime.reset(seed=None if seed is None else int(np.atleast_1d(seed)[0]))

    def act(self, x: np.ndarray) -> np.ndarray:
        """The env's joint targets (14,) for a state (n,)."""
        x = np.asarray(x, np.float64)
        return x[:N_JOINTS] + self._runtime.step(x[None])[0]

    def explain(self, x: np.ndarray) -> dict:
        """What a fresh query at x composes (demos, time indices, distances, weights)."""
        return self.policy_.explain(np.asarray(x, np.float64))

    @property
    def nbytes(self) -> int:
        return int(self.policy_.nbytes)

    def to_dict(self) -> dict:
        return {"name": "gpi", "aloha_task": self.task, "obs": "state", **self.config.to_dict()}
