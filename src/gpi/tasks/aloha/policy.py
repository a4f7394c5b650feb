"""GPI on ALOHA's 14 joints (the state policy: privileged object poses as environment terms).

State x = [qpos (14: each arm's 6 joints in rad, its gripper 0 closed … 1 open),
env_state (7 per object: position in m, wxyz quaternion)]: 21 dims for
transfer-cube, 28 for insertion.

Metric (`aloha_metric`): the robot part is the joints (Euclidean, rad) and the
grippers (× `grip_weight` rad per unit); the objects' positions (× `object_weight`
rad per m) and orientations (quaternion geodesic × `object_rot_weight`) are
environment terms: they rank demos, attraction never acts on them.

Frames (`AlohaConfig.frame`, `gpi.frames`): "object" (the presets) composes each
gripper's motion in the frame of the object its arm approaches and maps it to
joint targets through the env's own kinematics (`AlohaAdapter`); "world" the
same in world coordinates; "joints" is GPI on the joint targets, below.

The env takes absolute joint targets. GPI's velocity form on the joints: the
progression at κ is the demo's command offset u(κ) = a_κ − q_κ (where the demo's
target led its joints), the attraction is the pull onto the curve q_κ − q, and
the env command is q + Σ_K w [λ1 u(κ) + λ2 (q_κ − q)]. With λ1 = λ2 = 1 (the
paper's ALOHA setting) and K = 1 that is the demo's own target a_κ: position
control makes the two terms add up to following the nearest demo's next target,
and K > 1 blends the neighbours' targets. Horizon H (the paper: 100) runs
through `GPIRuntime`: after a query, H − 1 more steps follow the same demos with
κ advanced one sample per step, the attraction evaluated at each new observation.

The pixel policy (obs "pixels", the paper's recipe): x = [qpos (14), e (14)], e
the top image's embedding, the action the light CNN predicts from it
(`gpi.encoders.aloha_action`); the metric is the joint and gripper terms plus
`embed_weight` × ‖Δe‖ as an environment term. No object pose is observed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from gpi.control import GPIController, GPIParams, TaskConfig
from gpi.declared import DeclaredAdapter, Layout
from gpi.encoders.aloha_action import AlohaActionEncoder, read_embedding_database
from gpi.frames import frame_name
from gpi.io import write_json
from gpi.metrics import Euclidean, Quaternion, StateMetric, Term
from gpi.spec import TaskSpec
from gpi.tasks.aloha.declaration import aloha_declaration
from gpi.tasks.aloha.env import check_task
from gpi.tasks.aloha.kinematics import AlohaKinematics
from gpi.training import read_checkpoint

__all__ = [
    "ALOHA_PIXEL_PRESETS",
    "ALOHA_PRESETS",
    "OBS_KINDS",
    "AlohaAdapter",
    "AlohaConfig",
    "AlohaGPI",
    "aloha_config_of_declaration",
    "aloha_metric",
    "load_pixel_policy",
    "pixel_state",
    "record_embed_weight",
    "select_embed_weight",
    "state_dim",
    "with_overrides",
]

N_JOINTS = 14
GRIPPERS = (6, 13)
N_OBJECTS = {"transfer-cube": 1, "insertion": 2}
N_EMBED = 14  # the predicted action
OBS_KINDS = ("state", "pixels")
ALOHA_FRAMES = ("object", "world", "joints")
# compared on the encoder's validation episodes by `select_embed_weight`
EMBED_WEIGHTS = (0.0, 0.3, 1.0, 3.0, 10.0)


def _aloha_gpi() -> GPIParams:
    # backend numpy: with H = 100 the search runs once per 100 steps, and the compiled
    # search's runtime (numba, LLVM) costs 115 MB resident (the pixel policy's memory
    # target is 140 MB); the same demos and distances (transfer-cube heldout, state:
    # per-episode identical to "auto")
    return GPIParams(
        k=1, beta=1.0, lambda1=1.0, lambda2=1.0, projection="sample", backend="numpy"
    )


@dataclass(frozen=True)
class AlohaConfig(TaskConfig):
    """GPI's parameters on ALOHA (distances in rad of joint motion): the metric's
    weights, and `gpi` (β in 1 / the median step between consecutive demo states;
    the runtime's `horizon`: H, the steps that follow one query)."""

    grip_weight: float = 1.0  # rad per unit of normalised gripper opening
    object_weight: float = 10.0  # rad per m of object position
    object_rot_weight: float = 0.1  # rad per rad of object rotation
    embed_weight: float = 1.0  # pixels: rad per unit of embedding distance (rad, like joints)
    # "object": the grippers' motion composed in the approached object's frame and
    # mapped to joints by IK (`AlohaAdapter`); "world": the same in world
    # coordinates; "joints": GPI on the joint targets themselves (`AlohaAdapter`; the
    # class default, the policy the joint sweeps tuned; the state presets use "object")
    frame: str = "joints"
    gpi: GPIParams = field(default_factory=_aloha_gpi)

    def __post_init__(self):
        if self.gpi.k < 1:
            raise ValueError(f"k: expected >= 1, got {self.gpi.k}")
        object.__setattr__(self, "frame", frame_name(self.frame, ALOHA_FRAMES))


# chosen on the ALOHA `tune` seeds only, every run in docs/sweeps/aloha_<task>_tune.md
# (two passes of coordinate descent). transfer-cube (50 tune seeds): H = 1 / 10 / 100:
# 32 / 60 / 84%; K = 3 and the object weight 3 tied at 84%, 30 a higher reward, λ2 = 0.5
# lost (74%); second pass: K = 3 88%, then K = 2 with β = 0.1 (a softmax that blends
# the two) 88% with the higher reward. insertion (50 tune seeds): H = 1 / 10 / 100:
# 10 / 28 / 32%; λ2 = 0.5: 40%; the object weight 3: 42%; second pass: K = 3 44%,
# then K = 3 with β = 0.1: 66% (K = 2: 62%, β = 0.03: 56%). Those ran in the joint
# frame; at those settings the object frame then scored 100% against 88%
# (transfer-cube) and 94% against 66% (insertion) on the same tune seeds
# (docs/sweeps/aloha_<task>_frame_tune.md): the presets use it
def aloha_config_of_declaration(spec: TaskSpec) -> AlohaConfig:
    """The ALOHA config a task's declaration says (`transfer_cube.toml`,
    `insertion.toml`): its frame ("joints" without kinematics), the grippers' and the
    objects' weights against the arms' joints, GPI's parameters."""
    weights: dict[str, set] = {"arms": set(), "grippers": set(), "position": set(),
                               "rotation": set()}  # fmt: skip
    for t in spec.metric:
        if len(t.parts) > 1:
            kind = "grippers" if all(spec.part(p).kind == "gripper" for p in t.parts) else "arms"
        else:
            kind = t.coords
        if kind not in weights:
            raise ValueError(f"{spec.name}: metric[{t.label}]: an ALOHA declaration weighs "
                             "the arms, the grippers and each object's position and "
                             "rotation")  # fmt: skip
        weights[kind].add(t.weight)
    if weights["arms"] != {1.0} or any(len(w) != 1 for w in weights.values()):
        raise ValueError(f"{spec.name}: an ALOHA declaration weighs the arms by 1 and "
                         f"every object alike, got {weights}")  # fmt: skip
    frame = "joints" if spec.frame.kinematics is None else spec.frame.kind
    (grip,), (pos,), (rot,) = weights["grippers"], weights["position"], weights["rotation"]
    return AlohaConfig(grip_weight=grip, object_weight=pos, object_rot_weight=rot,
                       frame=frame, gpi=spec.gpi)  # fmt: skip


# the declarations' (transfer_cube.toml, insertion.toml), as chosen above
ALOHA_PRESETS: dict[str, AlohaConfig] = {
    task: aloha_config_of_declaration(aloha_declaration(task))
    for task in ("transfer-cube", "insertion")
}


# the paper's ALOHA setting (λ1 = λ2 = 1, H = 100, the nearest demo); the embedding
# weight is the encoder's own choice on its validation episodes (config.json), used
# unless the config overrides it
ALOHA_PIXEL_PRESETS: dict[str, AlohaConfig] = {
    "transfer-cube": AlohaConfig(frame="joints").replace(horizon=100),
    "insertion": AlohaConfig(frame="joints").replace(horizon=100),
}


def _check_obs(obs: str) -> None:
    if obs not in OBS_KINDS:
        raise ValueError(f"obs: expected one of {OBS_KINDS}, got {obs!r}")


def with_overrides(task: str, overrides: dict | None, obs: str = "state") -> AlohaConfig:
    """The task's preset for `obs` with the given fields changed."""
    check_task(task)
    _check_obs(obs)
    presets = ALOHA_PRESETS if obs == "state" else ALOHA_PIXEL_PRESETS
    return presets[task].replace(**(overrides or {}))


def state_dim(task: str, obs: str = "state") -> int:
    """The policy's state size: 14 joints + 7 per object, or + the 14-d embedding."""
    check_task(task)
    _check_obs(obs)
    return N_JOINTS + (7 * N_OBJECTS[task] if obs == "state" else N_EMBED)


def aloha_metric(task: str, cfg: AlohaConfig, obs: str = "state"):
    """The StateMetric over [qpos (14), env_state (7 per object)] of `task`, or with
    obs "pixels" over [qpos (14), embedding (14)]."""
    dim = state_dim(task, obs)
    arms = tuple(i for i in range(N_JOINTS) if i not in GRIPPERS)
    terms = [
        Term("joints", arms, Euclidean()),
        Term("grippers", GRIPPERS, Euclidean(), weight=cfg.grip_weight),
    ]
    if obs == "pixels":
        embed = tuple(range(N_JOINTS, N_JOINTS + N_EMBED))
        if cfg.embed_weight > 0:
            terms.append(Term("embedding", embed, Euclidean(), weight=cfg.embed_weight,
                              role="env"))  # fmt: skip
        return StateMetric(terms, dim)
    for j in range(N_OBJECTS[task]):
        o = N_JOINTS + 7 * j
        terms.append(Term(f"object{j}_pos", (o, o + 1, o + 2), Euclidean(),
                          weight=cfg.object_weight, role="env"))  # fmt: skip
        terms.append(Term(f"object{j}_quat", (o + 3, o + 4, o + 5, o + 6), Quaternion(),
                          weight=cfg.object_rot_weight, role="env"))  # fmt: skip
    return StateMetric(terms, dim)


class AlohaAdapter(DeclaredAdapter):
    """ALOHA's part of GPI's controller: the task's declaration (`aloha_declaration`)
    acting in `frame`. "joints": the state as it is, the env command the joints plus
    the runtime's offset, q + u (absolute joint targets); "object" (or "world"): each
    gripper's motion composed in the frame of the object its arm approaches (the
    identity while it holds it) and mapped to the arm's joint targets by damped least
    squares (`gpi.kinematics.KinematicFrame` on the declared chains), the grippers
    taking the runtime's command, as in the joint frame."""

    def __init__(self, task: str, obs: str = "state", frame: str = "joints",
                 params: GPIParams | None = None):  # fmt: skip
        spec = aloha_declaration(task, obs, frame, params)
        super().__init__(spec, Layout.indexed(spec))
        self.task, self.obs, self.frame = task, obs, frame
        self.P = self.hold = None

    def prepare(self, policy) -> None:
        """The per-demo-state tables the composition reads (`KinematicFrame.prepare`):
        grasp points `P` and hold phases `hold`."""
        super().prepare(policy)
        if self.kinematic is not None:
            self.P, self.hold = self.kinematic.P, self.kinematic.hold

    def curves(self, obs_row: np.ndarray, policy, rows: np.ndarray) -> dict:
        """The demo's two grasp points (forward kinematics of its joints), in the world;
        per demo, computed once (the object and world frames have them from `prepare`)."""
        if self.P is not None:
            P = self.P[rows]
        else:
            cache = self.__dict__.setdefault("_curves", {})
            key = (int(rows[0]), int(rows.size))
            if key not in cache:
                if getattr(self, "_kin", None) is None:  # built once, on the first demo drawn
                    self._kin = AlohaKinematics(self.task)
                cache[key] = self._kin.site_poses(
                    np.asarray(policy.demos_.states[rows, :N_JOINTS])
                )[0]
            P = cache[key]
        return {"left_grasp": P[:, 0], "right_grasp": P[:, 1]}

    def to_dict(self) -> dict:
        out = {"aloha_task": self.task, "obs": self.obs}
        return out if self.frame == "joints" else {**out, "frame": self.frame}


class AlohaGPI(GPIController):
    """GPI for one ALOHA task: `fit(DemoSet)` (states [qpos, env_state], or with obs
    "pixels" [qpos, embedding]; absolute joint-target actions), `act(x)` → the env's
    14 joint targets (GPI's controller with `AlohaAdapter`)."""

    def __init__(self, task: str, config: AlohaConfig | None = None, obs: str = "state"):
        super().__init__()
        check_task(task)
        _check_obs(obs)
        self.task = task
        self.obs = obs
        self.config = config or with_overrides(task, None, obs)
        if obs == "pixels" and self.config.frame != "joints":
            raise ValueError(
                f"frame: {self.config.frame!r} needs the objects' poses, which the pixel "
                "policy (the action CNN) does not observe; use 'joints'"
            )

    def fit(self, demos) -> AlohaGPI:
        cfg = self.config
        dim = state_dim(self.task, self.obs)
        states = [np.asarray(o, np.float64) for o in demos.observations]
        if states[0].shape[1] != dim:
            what = "env_state 7 per object" if self.obs == "state" else "embedding 14"
            raise ValueError(f"demos: {states[0].shape[1]}-D states, {self.task} ({self.obs}) "
                             f"needs {dim} ([qpos 14, {what}])")  # fmt: skip
        offsets = [
            np.asarray(a, np.float64) - s[:, :N_JOINTS] for s, a in zip(states, demos.actions)
        ]
        metric = aloha_metric(self.task, cfg, self.obs)
        policy = cfg.gpi.policy(metric, list(range(N_JOINTS))).fit(states, offsets)
        self.n_demos_ = len(states)
        adapter = AlohaAdapter(self.task, self.obs, cfg.frame, cfg.gpi)
        adapter.prepare(policy)
        self.bind(policy, adapter, cfg.gpi.runtime)
        return self

    def to_dict(self) -> dict:
        return {"name": "gpi", "aloha_task": self.task, "obs": self.obs, **self.config.to_dict()}


def load_pixel_policy(task: str, folder, overrides: dict | None = None):
    """(encoder, fitted pixel AlohaGPI, demos) from an action-CNN checkpoint folder: its
    demo database, and its chosen embedding weight unless `overrides` sets one."""

    encoder = AlohaActionEncoder.load(folder)
    trained_on = encoder.record.get("data", {}).get("task")
    if trained_on not in (None, task):
        raise ValueError(f"encoder: {folder} was trained on {trained_on!r}, not {task!r}")
    overrides = dict(overrides or {})
    chosen = encoder.record.get("embed_weight_selection", {}).get("chosen")
    if chosen is not None:
        overrides.setdefault("embed_weight", chosen)
    demos = read_embedding_database(folder)
    policy = AlohaGPI(task, with_overrides(task, overrides, "pixels"), "pixels").fit(demos)
    return encoder, policy, demos


def record_embed_weight(task: str, folder) -> dict:
    """Choose the embedding weight of an action-CNN checkpoint on its validation
    episodes (`select_embed_weight`) and record it in its config.json (atomically);
    returns the selection."""
    from pathlib import Path

    meta = read_checkpoint(folder, "aloha_action")
    meta["embed_weight_selection"] = select_embed_weight(
        task, read_embedding_database(folder), meta["val_episodes"]
    )
    write_json(Path(folder) / "config.json", meta)
    return meta["embed_weight_selection"]


def pixel_state(encoder, qpos: np.ndarray, frame: np.ndarray) -> np.ndarray:
    """The pixel policy's state [qpos (14), embedding (14)] of the joints and the top
    camera's frame (240×320 uint8)."""
    return np.r_[np.asarray(qpos, np.float64), encoder.embed(frame)]


def select_embed_weight(task: str, demos, val_episodes, config: AlohaConfig | None = None,
                        weights=EMBED_WEIGHTS) -> dict:  # fmt: skip
    """The pixel metric's embedding weight, chosen on demo data alone (no env seed).

    For each weight w, the validation episodes' states (whose embeddings the encoder
    never trained on, as at run time) at the steps where the policy queries, t = 0,
    H, 2H, … (H = the config's horizon), find their nearest state among the
    training episodes under the pixel metric; the score is the error between that
    demo's command offsets a − q and the validation episode's own over the H steps
    that follow (the policy then follows that demo), averaged. At t = 0 every demo
    starts from the same joints: the embedding alone can tell where the cube is.
    Returns {"weights", "mean_offset_error_rad", "chosen", "horizon"}.
    """
    cfg = config or with_overrides(task, None, "pixels")
    val = set(int(e) for e in val_episodes)
    if not val or not val < set(range(demos.n_episodes)):
        raise ValueError(f"val_episodes: expected a proper subset of 0..{demos.n_episodes - 1}")
    train_ids = [i for i in range(demos.n_episodes) if i not in val]
    obs = [np.asarray(o, np.float64) for o in demos.observations]
    offsets = [np.asarray(a, np.float64) - o[:, :N_JOINTS] for o, a in zip(obs, demos.actions)]
    train_x = np.concatenate([obs[i] for i in train_ids])
    train_ep = np.concatenate([np.full(len(obs[i]), j) for j, i in enumerate(train_ids)])
    train_t = np.concatenate([np.arange(len(obs[i])) for i in train_ids])
    h = int(cfg.gpi.runtime.horizon)
    errors = []
    for w in weights:
        metric = aloha_metric(task, cfg.replace(embed_weight=float(w)), "pixels")
        errs = []
        for i in sorted(val):
            steps_at = np.arange(0, len(obs[i]), h)
            nearest = metric.pairwise(obs[i][steps_at], train_x).argmin(axis=1)
            for t, n in zip(steps_at, nearest):
                demo = offsets[train_ids[train_ep[n]]]
                steps = min(h, len(obs[i]) - t, len(demo) - train_t[n])
                d = demo[train_t[n] : train_t[n] + steps] - offsets[i][t : t + steps]
                errs.append(float(np.linalg.norm(d, axis=1).mean()))
        errors.append(float(np.mean(errs)))
    return {"weights": [float(w) for w in weights], "mean_offset_error_rad": errors,
            "chosen": float(weights[int(np.argmin(errors))]), "horizon": h}  # fmt: skip
