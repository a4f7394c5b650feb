"""Adroit hand (gymnasium-robotics): the DAPG expert policies and their demonstrations.

D4RL's Adroit `*-expert` datasets were recorded from the DAPG expert
policies; those datasets cannot be downloaded here, but the policies ship
with gpi as plain arrays (`gpi/data/adroit/`, Apache-2.0), so the same kind
of demonstrations can be made: `generate_adroit_demos` runs the expert in the
real env (numpy forward pass, no torch) with D4RL's sampled actions (or the
mean), and keeps the successful episodes unless told otherwise.

Needs the `adroit` extra (gymnasium-robotics, mujoco).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ADROIT_JOINTS",
    "ADROIT_PRESETS",
    "ADROIT_TASKS",
    "AdroitConfig",
    "AdroitDemos",
    "AdroitGPI",
    "ExpertController",
    "ExpertPolicy",
    "default_adroit_demos",
    "demo_seed_range",
    "AdroitEpisodeRunner",
    "adroit_policy",
    "load_adroit_demos",
    "generate_adroit_demos",
    "load_door_human_demos",
    "make_adroit_env",
]

ADROIT_TASKS = {
    "door": "AdroitHandDoor-v1",
    "hammer": "AdroitHandHammer-v1",
    "pen": "AdroitHandPen-v1",
    "relocate": "AdroitHandRelocate-v1",
}
NOISE = ("sampled", "mean")


def _check_task(task: str) -> None:
    if task not in ADROIT_TASKS:
        raise ValueError(f"task: expected one of {sorted(ADROIT_TASKS)}, got {task!r}")


def make_adroit_env(task: str, **kwargs):
    """The real gymnasium-robotics Adroit env of `task` (MuJoCo; headless)."""
    _check_task(task)
    import gymnasium as gym
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    return gym.make(ADROIT_TASKS[task], **kwargs)


class ExpertPolicy:
    """A DAPG expert: a tanh MLP with input and output affine maps and a Gaussian head.

    mean = (tanh(tanh(x̂ W0ᵀ + b0) W1ᵀ + b1) W2ᵀ + b2) · out_scale + out_shift,
    x̂ = (obs − in_shift) / (in_scale + 1e-8); sampled = mean + exp(log_std_val)·N(0, I).
    """

    def __init__(self, arrays: dict[str, np.ndarray], meta: dict | None = None):
        need = (
            "W0",
            "b0",
            "W1",
            "b1",
            "W2",
            "b2",
            "in_shift",
            "in_scale",
            "out_shift",
            "out_scale",
            "log_std_val",
        )
        missing = [k for k in need if k not in arrays]
        if missing:
            raise ValueError(f"expert policy: missing arrays {missing}")
        try:
            self.a = {k: np.asarray(arrays[k], dtype=np.float32) for k in need}
        except (TypeError, ValueError) as exc:
            raise ValueError(f"expert policy: arrays are not numeric ({exc})") from None
        bad = [k for k, v in self.a.items() if not np.all(np.isfinite(v))]
        if bad:
            raise ValueError(f"expert policy: arrays {bad} contain NaN or inf")
        self._check_shapes()
        self.meta = meta or {}
        self.obs_dim = int(self.a["W0"].shape[1])
        self.act_dim = int(self.a["W2"].shape[0])

    def _check_shapes(self) -> None:
        """The layers must chain: W0 (h0, n), W1 (h1, h0), W2 (m, h1), biases and
        affine maps of the matching sizes; the message names the first mismatch."""
        a = self.a
        for k in ("W0", "W1", "W2"):
            if a[k].ndim != 2:
                raise ValueError(f"expert policy: {k} must be 2-D [out, in], got {a[k].shape}")
        n, m = a["W0"].shape[1], a["W2"].shape[0]
        want = {
            "W1": (a["W1"].shape[0], a["W0"].shape[0]),
            "W2": (m, a["W1"].shape[0]),
            "b0": (a["W0"].shape[0],),
            "b1": (a["W1"].shape[0],),
            "b2": (m,),
            "in_shift": (n,),
            "in_scale": (n,),
            "out_shift": (m,),
            "out_scale": (m,),
            "log_std_val": (m,),
        }
        for k, shape in want.items():
            if a[k].shape != shape:
                raise ValueError(
                    f"expert policy: {k} has shape {a[k].shape}, expected {shape} "
                    f"(W0 {a['W0'].shape}, W1 {a['W1'].shape}, W2 {a['W2'].shape})"
                )

    @classmethod
    def from_file(cls, path, meta: dict | None = None) -> ExpertPolicy:
        """An expert from a plain `.npz` (the arrays of the README; no pickle):
        a path or an open binary file."""
        import zipfile

        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except FileNotFoundError:
            raise ValueError(f"{path}: no such expert policy file") from None
        except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
            raise ValueError(f"{path}: not a readable .npz expert policy ({exc})") from None
        try:
            return cls(arrays, meta)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    @classmethod
    def load(cls, task: str) -> ExpertPolicy:
        """The expert shipped with gpi for `task` (plain npz, loaded without pickle)."""
        from importlib import resources

        _check_task(task)
        root = resources.files("gpi.data").joinpath("adroit")
        meta = json.loads(root.joinpath(f"{task}_policy.json").read_text())
        with root.joinpath(f"{task}_policy.npz").open("rb") as f:
            return cls.from_file(f, meta)

    def mean_action(self, obs: np.ndarray) -> np.ndarray:
        a = self.a
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(f"obs: expected (..., {self.obs_dim}), got {obs.shape}")
        x = (obs - a["in_shift"]) / (a["in_scale"] + 1e-8)
        x = np.tanh(x @ a["W0"].T + a["b0"])
        x = np.tanh(x @ a["W1"].T + a["b1"])
        return (x @ a["W2"].T + a["b2"]) * a["out_scale"] + a["out_shift"]

    def act(self, obs: np.ndarray, noise: str = "sampled", rng=None) -> np.ndarray:
        if noise not in NOISE:
            raise ValueError(f"noise: expected one of {NOISE}, got {noise!r}")
        mean = self.mean_action(obs).astype(np.float64)
        if noise == "mean":
            return mean
        rng = rng if rng is not None else np.random.default_rng()
        return mean + np.exp(self.a["log_std_val"]) * rng.standard_normal(mean.shape)


@dataclass
class AdroitDemos:
    """Episodes of observations (T, obs_dim), actions (T, act_dim), rewards (T), success."""

    task: str
    observations: list[np.ndarray]
    actions: list[np.ndarray]
    rewards: list[np.ndarray]
    success: np.ndarray
    meta: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return int(sum(len(o) for o in self.observations))

    def head(self, n: int) -> AdroitDemos:
        """The first `n` episodes. The recorded seed range stays that of the whole
        generation (a superset of the seeds these came from)."""
        if not 1 <= n <= len(self.observations):
            raise ValueError(f"n: expected 1..{len(self.observations)}, got {n}")
        return AdroitDemos(
            self.task,
            self.observations[:n],
            self.actions[:n],
            self.rewards[:n],
            self.success[:n],
            dict(self.meta),
        )

    def save(self, path) -> None:
        from gpi.io import write_npz

        write_npz(
            path,
            {
                "observations": np.concatenate(self.observations),
                "actions": np.concatenate(self.actions),
                "rewards": np.concatenate(self.rewards),
                "episode_ends": np.cumsum([len(o) for o in self.observations]),
                "success": np.asarray(self.success, dtype=bool),
            },
            {"task": "adroit", "adroit_task": self.task, **self.meta},
        )

    @classmethod
    def load(cls, path) -> AdroitDemos:
        """A file written by `save`."""
        from gpi.data import load_demos

        return cls.from_demo_set(load_demos(path, format="gpi-npz"))

    @classmethod
    def from_demo_set(cls, d) -> AdroitDemos:
        """From a `gpi.data.DemoSet` of an Adroit file written by `save`."""
        if d.info.get("task") != "adroit":
            raise ValueError(f"{d.path}: not an Adroit demonstration file")
        extra = {k: v for k, v in d.info.items() if k not in ("task", "adroit_task", "success")}
        return cls(d.info["adroit_task"], d.observations, d.actions, d.extras["rewards"],
                   success=d.info["success"], meta=extra)  # fmt: skip


def generate_adroit_demos(
    task: str,
    n_episodes: int,
    seed: int = 0,
    noise: str = "sampled",
    keep_failed: bool = False,
    max_attempts: int | None = None,
    progress: bool = True,
) -> AdroitDemos:
    """`n_episodes` expert episodes of `task` (env seeds seed, seed+1, …; the env's
    step limit), D4RL-style sampled actions by default; failed episodes are
    dropped unless `keep_failed` (at most `max_attempts` episodes are run)."""
    if n_episodes < 1:
        raise ValueError(f"episodes: expected >= 1, got {n_episodes}")
    expert = ExpertPolicy.load(task)
    env = make_adroit_env(task)
    rng = np.random.default_rng(seed)
    max_attempts = max_attempts or 4 * n_episodes
    obs_l, act_l, rew_l, succ = [], [], [], []
    attempts = 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_episodes, desc=f"adroit {task}", unit="ep")
    while len(obs_l) < n_episodes and attempts < max_attempts:
        obs, _ = env.reset(seed=seed + attempts)
        attempts += 1
        ep_obs, ep_act, ep_rew, ok = [], [], [], False
        done = False
        while not done:
            a = expert.act(obs, noise, rng)
            ep_obs.append(np.asarray(obs, dtype=np.float64))
            ep_act.append(a)
            obs, r, terminated, truncated, info = env.step(a)
            ep_rew.append(float(r))
            ok = ok or bool(info.get("success", False))
            done = terminated or truncated
        if ok or keep_failed:
            obs_l.append(np.array(ep_obs))
            act_l.append(np.array(ep_act))
            rew_l.append(np.array(ep_rew))
            succ.append(ok)
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    env.close()
    if len(obs_l) < n_episodes:
        raise ValueError(
            f"{task}: only {len(obs_l)} successful episodes in {attempts} attempts "
            f"(keep_failed=True keeps the others)"
        )
    meta = {"noise": noise, "seed": seed, "attempts": attempts, "source": "DAPG expert"}
    return AdroitDemos(task, obs_l, act_l, rew_l, np.array(succ), meta)


def load_door_human_demos(path) -> AdroitDemos:
    """The 25 teleoperated Door demonstrations (`door_human_demos.npz`: keys
    demo{i}/observations, /actions, /rewards), a second, harder data set.
    Success is not recorded in them: it is marked unknown (False)."""
    from gpi.data import load_demos

    return _human_demos(load_demos(path, format="episodes-npz"))


def _human_demos(d) -> AdroitDemos:
    """Door demos from a DemoSet in the human demonstrations' layout."""
    ids = d.info["episode_ids"]
    if "rewards" not in d.extras:
        raise ValueError(f"{d.path}: no demo{{i}}/rewards arrays")
    obs = [np.asarray(o, np.float64) for o in d.observations]
    act = [np.asarray(a, np.float64) for a in d.actions]
    rew = [np.asarray(r, np.float64) for r in d.extras["rewards"]]
    for i, (o, a) in enumerate(zip(obs, act)):
        if o.shape[1] != 39 or a.shape[1] != 28 or len(o) != len(a):
            raise ValueError(
                f"{d.path}: demo{ids[i]} has {o.shape} observations, {a.shape} actions"
            )
    return AdroitDemos("door", obs, act, rew, np.zeros(len(ids), bool), {"source": "human"})


# -- GPI on the hand ----------------------------------------------------------------------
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
# the original environments' stricter rule: success on more than this many steps
STRICT_SUCCESS_STEPS = {"door": 25, "hammer": 25, "pen": 20, "relocate": 25}

_RANGES: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def action_ranges(task: str) -> tuple[np.ndarray, np.ndarray]:
    """(mid, half-range) of each actuator's control range: the env maps an action
    a ∈ [−1, 1] to the joint target mid + a · half-range."""
    if task not in _RANGES:
        env = make_adroit_env(task)
        u = env.unwrapped
        _RANGES[task] = (np.array(u.act_mean, np.float64), np.array(u.act_rng, np.float64))
        env.close()
    return _RANGES[task]


@dataclass(frozen=True)
class AdroitConfig:
    """GPI on the full observation, standardised on the demos.

    d(x, y) = ‖z_J(x) − z_J(y)‖ + object_weight · ‖z_O(x) − z_O(y)‖ with z the
    standardised observation, J the actuated joints (robot term: attraction acts
    there) and O the rest (object, target, palm: it only ranks demos). The action is
    λ1 · (the demo's joint-target command at κ) + λ2 · (q_κ − q) / half-range, the
    attraction toward the nearest demo state's joints in action units, summed
    over the K nearest demos with w = softmax(−β d), then clipped to [−1, 1].
    """

    k: int = 1
    beta: float = 1.0
    lambda1: float = 1.0
    lambda2: float = 0.5
    object_weight: float = 1.0
    projection: str = "sample"
    backend: str = "auto"
    # the paper's suppression (appendix C): the demo states used in the last M
    # queries are left out, so a stalled κ must move on (0: off, a pure policy)
    suppress_steps: int = 0

    def to_dict(self) -> dict:
        return dict(self.__dict__)


# Per-task settings, chosen on tune seeds 2000000+ with 1,000 demos (never on
# evaluation seeds); docs/sweeps/adroit_tune.md lists what was tried. Hammer and
# Pen: the defaults (K = 1 reached 100 / 96%; K = 5 lost Pen episodes, 90%).
# Relocate: K = 1 reached 70–80%, K = 5 with a soft β = 0.3 and λ2 = 0.2 reached
# 100%. Door: the same K = 5 setting, 0 failures in 550 tune episodes against 3
# for K = 1.
ADROIT_PRESETS: dict[str, AdroitConfig] = {
    "door": AdroitConfig(k=5, beta=0.3, lambda2=0.2),
    "hammer": AdroitConfig(),
    "pen": AdroitConfig(),
    "relocate": AdroitConfig(k=5, beta=0.3, lambda2=0.2),
}


class AdroitGPI:
    """GPI for one Adroit task: `fit(AdroitDemos)`, then `act(obs)` → action in [−1, 1]."""

    def __init__(self, task: str, config: AdroitConfig | None = None):
        _check_task(task)
        self.task = task
        self.config = config or ADROIT_PRESETS[task]

    def _policy(self, n: int, scale: np.ndarray):
        from gpi.metrics import Euclidean, StateMetric, Term
        from gpi.policy import GPIPolicy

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
        return GPIPolicy(
            k=cfg.k,
            beta=cfg.beta,
            lambda1=cfg.lambda1,
            lambda2=cfg.lambda2,
            metric=metric,
            actuated=joints,
            attraction_gain=gain,
            projection=cfg.projection,
            # actions are absolute joint targets: at a demo's end, hold its last command
            stop_at_end=False,
            # joint targets, not displacements of the state: no λ2 < 2 bound applies
            check_stability=False,
            backend=cfg.backend,
        )

    def fit(self, demos: AdroitDemos) -> AdroitGPI:
        if demos.task != self.task:
            raise ValueError(f"demos: {demos.task!r} demonstrations for a {self.task!r} policy")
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
        self.reset()
        return self

    def reset(self, seed=None, env_ids=None) -> None:
        """Start an episode (clears what suppression remembers); one env."""
        if env_ids is not None and list(env_ids) != [0]:
            raise ValueError(f"env_ids: AdroitGPI drives one env, got {list(env_ids)}")
        if seed is not None and np.ndim(seed):
            seed = int(np.atleast_1d(seed)[0])
        self._runtime = None
        if self.config.suppress_steps > 0:
            from gpi.runtime import GPIRuntime, RuntimeOptions

            options = RuntimeOptions(suppress_steps=self.config.suppress_steps)
            self._runtime = GPIRuntime(self.policy_, options)
            self._runtime.reset(seed=seed)

    def standardise(self, obs: np.ndarray) -> np.ndarray:
        return (np.asarray(obs, dtype=np.float64) - self.mean_) / self.scale_

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions in [−1, 1] for one observation (39,) or a batch (B, 39) (B = 1 with
        suppression, which remembers one env's past queries)."""
        z = self.standardise(obs)
        if self._runtime is not None:
            u = self._runtime.step(z)
        else:
            u = self.policy_.act(z) if z.ndim == 1 else self.policy_.act_batch(z)
        return np.clip(u, -1.0, 1.0)

    def explain(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """What `act` composed (demos, time indices, distances, weights, terms)."""
        return self.policy_.explain(self.standardise(obs))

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
        from gpi.policy import GPIPolicy

        policy = GPIPolicy.load(path)
        meta = policy.metadata_.get("adroit")
        if meta is None:
            raise ValueError(f"{path}: a GPI policy, but not an Adroit one (no 'adroit' metadata)")
        self = cls(meta["task"], AdroitConfig(**meta["config"]))
        self.mean_ = np.asarray(meta["mean"], np.float64)
        self.scale_ = np.asarray(meta["scale"], np.float64)
        self.n_demos_ = int(meta["n_demos"])
        self.policy_ = policy
        self.reset()
        return self


class ExpertController:
    """The DAPG expert as a policy under the same harness (its mean action)."""

    def __init__(self, task: str):
        self.task = task
        self.expert = ExpertPolicy.load(task)

    def reset(self, seed=None, env_ids=None) -> None:
        """The mean action has nothing to forget."""

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The expert's mean action for (obs_dim,) or (B, obs_dim) observations."""
        return np.clip(self.expert.mean_action(obs).astype(np.float64), -1.0, 1.0)

    @property
    def nbytes(self) -> int:
        return int(sum(v.nbytes for v in self.expert.a.values()))

    def to_dict(self) -> dict:
        return {"name": "expert", "adroit_task": self.task, "noise": "mean"}


def demo_seed_range(demos: AdroitDemos) -> tuple[int, int] | None:
    """The env seeds the demos were generated from, [seed, seed + attempts), or None."""
    if "seed" not in demos.meta or "attempts" not in demos.meta:
        return None
    a = int(demos.meta["seed"])
    return a, a + int(demos.meta["attempts"])


def default_adroit_demos(
    task: str, n_episodes: int = 1000, seed: int = 0, cache_dir=None, progress: bool = True
) -> AdroitDemos:
    """`n_episodes` expert episodes of `task` from env seeds `seed`, … (sampled
    actions, successes kept), generated on first use and cached under
    $GPI_DATA_DIR (or ~/.cache/gpi)/adroit. Generation is sequential, so a cached
    larger set from the same seed holds these as its first `n_episodes`: it is
    used, cut, instead of generating again."""
    import os
    import re
    from pathlib import Path

    _check_task(task)
    root = Path(cache_dir or os.environ.get("GPI_DATA_DIR") or Path.home() / ".cache" / "gpi")
    root = root / "adroit"
    found = []
    for f in root.glob(f"{task}_expert_seed{seed}_*.npz") if root.exists() else ():
        m = re.fullmatch(rf"{task}_expert_seed{seed}_(\d+)\.npz", f.name)
        if m and int(m.group(1)) >= n_episodes:
            found.append((int(m.group(1)), f))
    if found:
        demos = AdroitDemos.load(min(found)[1])
        return demos.head(n_episodes)
    demos = generate_adroit_demos(task, n_episodes, seed=seed, progress=progress)
    demos.save(root / f"{task}_expert_seed{seed}_{n_episodes}.npz")
    return demos


def adroit_policy(spec: dict):
    """The policy a spec names, and what the results record of it: (policy, extra).

    spec: {"task", "policy": "gpi" | "expert", "demos": a demonstration file or
    None (the cached default set), "n_demos": None or N (the first N), "config":
    AdroitConfig fields changed from the task's preset, "progress": a bar while the
    default set is generated (the first time)}."""
    from dataclasses import replace

    task = spec["task"]
    if spec.get("policy", "gpi") == "expert":
        return ExpertController(task), {}
    extra = {}
    path, n = spec.get("demos"), spec.get("n_demos")
    if path is not None:
        demos = load_adroit_demos(path)
        if demos.task != task:
            raise ValueError(f"--demos: {path} holds {demos.task!r} demos, not {task!r}")
        if n is not None:
            demos = demos.head(min(n, len(demos.observations)))
        extra["demos"] = str(path)
    else:
        n = n or 1000
        demos = default_adroit_demos(task, n, progress=bool(spec.get("progress")))
        extra["demos"] = f"default: {n} expert episodes (sampled actions), env seeds from 0"
    seeds = demo_seed_range(demos)
    config = replace(ADROIT_PRESETS[task], **(spec.get("config") or {}))
    policy = AdroitGPI(task, config).fit(demos)
    extra.update(
        n_demos=len(demos.observations),
        n_demo_states=demos.n_steps,
        demo_seeds=None if seeds is None else list(seeds),
    )
    return policy, extra


def load_adroit_demos(path) -> AdroitDemos:
    """A demonstration file of either layout: `AdroitDemos.save`, or one array per
    episode (the human demonstrations)."""
    from gpi.data import load_demos

    try:
        d = load_demos(path)  # read once, whichever layout
    except (ValueError, OSError) as exc:
        raise ValueError(f"--demos: {path}: not a readable demonstration file ({exc})") from None
    return _human_demos(d) if d.format == "episodes-npz" else AdroitDemos.from_demo_set(d)


class AdroitEpisodeRunner:
    """The evaluation harness's runner for Adroit (`gpi.eval.harness.RUNNERS`).

    Episodes on env seeds, each run to the env's step limit (200).
    `success`: the env's `info["success"]` at any step (the rule D4RL-era papers
    report); `success_strict`: success on more than 25 steps (20 for Pen), the
    original environments' rule. Latency is the policy call alone (observation
    in, action out). Evaluation seeds that overlap the seeds the demos were
    generated from are refused (`check_seeds`).
    """

    def __init__(self, spec: dict):
        task = spec["task"]
        _check_task(task)
        self.task = task
        self.policy, self.extra = adroit_policy(spec)
        render = bool(spec.get("render"))
        if render:
            import os

            os.environ.setdefault("MUJOCO_GL", "egl")  # headless software rendering
        self.env = make_adroit_env(task, render_mode="rgb_array" if render else None)
        self.strict = STRICT_SUCCESS_STEPS[task]
        self._warm = False

    def check_seeds(self, seeds: tuple[int, int]) -> None:
        from gpi.eval.harness import check_demo_seed_overlap

        check_demo_seed_overlap(seeds, self.extra.get("demo_seeds"))

    def describe(self) -> dict:
        return {
            "task": "adroit",
            "result": {
                "adroit_task": self.task,
                "env_id": ADROIT_TASKS[self.task],
                "success_rule": "info['success'] at any step within the env's 200 steps",
                "strict_rule": f"info['success'] on more than {self.strict} of the 200 steps",
            },
            "policy": {**self.policy.to_dict(), **self.extra},
            "n_demo_states": self.extra.get("n_demo_states"),
            "policy_bytes": int(self.policy.nbytes),
        }

    def run_batch(self, jobs: list, max_steps: int) -> dict:
        import time

        env, policy = self.env, self.policy
        if not self._warm:  # compiled kernels, not timed
            obs, _ = env.reset(seed=jobs[0][0])
            for _ in range(3):
                policy.act(obs)
            self._warm = True
        episodes, call_us = [], []
        for seed, _policy_seed, video in jobs:
            obs, _ = env.reset(seed=seed)
            policy.reset(seed=seed)
            frames = [] if video is not None else None
            ok_steps, first, steps, done = 0, None, 0, False
            while not done and steps < max_steps:
                t = time.perf_counter()
                action = policy.act(obs)
                call_us.append((time.perf_counter() - t) * 1e6)
                obs, _, terminated, truncated, info = env.step(action)
                steps += 1
                if info.get("success", False):
                    ok_steps += 1
                    first = steps if first is None else first
                if frames is not None:
                    frames.append(env.render())
                done = terminated or truncated
            episode = {
                "max_reward": None,
                "success": ok_steps > 0,
                "success_strict": ok_steps > self.strict,
                "success_steps": ok_steps,
                "first_success_step": first,
                "steps": steps,
            }
            if frames is not None:
                from pathlib import Path

                from gpi.eval.video import write_mp4

                tag = "success" if ok_steps > 0 else "fail"
                name = f"adroit_{self.task}_seed{seed}_{tag}.mp4"
                episode["_video"] = str(write_mp4(Path(video).parent / name, frames, 25))
            episodes.append(episode)
        return {"episodes": episodes, "call_us": call_us}
