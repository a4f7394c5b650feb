"""The evaluation harness's runner for PushT: a vector env and a batched controller."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gpi.baselines.diffusion import DiffusionPolicy
from gpi.control import POLICY_REFIT_FREE, REFIT_FREE, ObservationWrapper
from gpi.data.pusht import (
    PUSHT_DEMOS,
    load_extra_pusht_demos,
    load_pusht_generated,
    load_pusht_lowdim,
)
from gpi.eval.episodes import EpisodeRunnerBase, RunSpec, check_choice
from gpi.eval.gym_env import GymEpisodeEnv
from gpi.spec import SuccessDecl
from gpi.tasks.pusht.adapter import WORKSPACE
from gpi.tasks.pusht.baselines import DPController, KNNController, build_knn_policy
from gpi.tasks.pusht.config import (
    PushTConfig,
    add_pusht_demos,
    build_pusht_policy,
    load_policy_file,
    select_pusht_demos,
)
from gpi.tasks.pusht.controller import PushTController
from gpi.tasks.pusht.encoders import (
    DEFAULT_POSE_CHECKPOINT,
    ENCODERS,
    POSE_ENCODERS,
    PixelStateEncoder,
    load_encoder,
    shipped_checkpoint,
)
from gpi.tasks.pusht.env import OBS_TYPES, dp_reset_options, make_env
from gpi.tasks.pusht.latent import (
    DEFAULT_CHECKPOINTS,
    LatentObservationEncoder,
    build_latent_policy,
    generated_latents,
    latent_database,
    load_latent_encoder,
)
from gpi.tasks.pusht.protocols import PUSHT_PROTOCOLS

__all__ = ["PushTEpisodeRunner", "PushTRun"]

# the step limit of every PushT protocol (gym-pusht's own), when the caller gives none
MAX_STEPS = PUSHT_PROTOCOLS["dp"].max_steps


@dataclass(frozen=True)
class PushTRun(RunSpec):
    """A PushT run: `config` (a PushTConfig dict) or `policy_file` (with `overrides`
    of the fields a fit does not fix); `data`: a zarr (None: the demos embedded in
    gpi); `demos`: "human" or "human+generated" (the generated set shipped in gpi
    added, before any extra demos); `demo_episodes`: fit on these episodes only;
    `extra_demos` (e.g. `gpi data generate pusht`, appended with `GPIPolicy.add`;
    `extra_episodes`: their first N only); `record`: "states", "actions", "images"
    (each episode's env states, actions and 96×96 renders, as artifacts); `reset`:
    "dp" or "env" (gym-pusht's own, as lerobot-eval); `obs`: "state" or "pixels" (with
    `encoder`, default "segment", and its `checkpoint`); `policy`: "gpi", "knn" or "dp"
    (`checkpoint`, `sampler`); `io_dtype`: "float32" as LeRobot passes them; `preset`:
    the preset the config came from (recorded)."""

    config: dict | None = None
    policy_file: str | None = None
    overrides: dict | None = None
    data: str | None = None
    demos: str = "human"
    demo_episodes: tuple[int, ...] | None = None
    extra_demos: tuple[str, ...] = ()
    extra_episodes: int | None = None
    record: tuple[str, ...] = ()
    reset: str = "dp"
    obs: str = "state"
    encoder: str | None = None
    policy: str = "gpi"
    checkpoint: str | None = None
    sampler: str = "ddim10"
    io_dtype: str | None = None
    preset: str | None = None

    def __post_init__(self):
        super().__post_init__()
        check_choice("reset", self.reset, ("dp", "env"))
        check_choice("obs", self.obs, sorted(OBS_TYPES))
        check_choice("policy", self.policy, ("gpi", "knn", "dp"))
        check_choice("demos", self.demos, PUSHT_DEMOS)
        if self.encoder is not None:
            check_choice("encoder", self.encoder, ENCODERS)
        unknown = set(self.record) - {"states", "actions", "images"}
        if unknown:
            raise ValueError(f"record: expected states, actions, images; got {sorted(unknown)}")
        if self.config is None and not self.policy_file:
            raise ValueError("pusht: a config (PushTConfig fields) or a policy_file")


class PushTEpisodeRunner(EpisodeRunnerBase):
    """One worker's vector env + batched controller for the evaluation harness, built
    from a `PushTRun`.

    `run_batch` plays a list of episodes on a gymnasium `SyncVectorEnv` of B
    PushT envs (`envs`): each step is one `act_batch`-style call for all running
    envs; an env that finishes takes the next episode. Every episode's env
    and random stream depend only on its own seeds, so results do not depend
    on B (tested).
    """

    Spec = PushTRun

    def __init__(self, spec: dict | PushTRun):
        self.spec = spec = PushTRun.of(spec)
        self.n_envs = spec.envs
        self.reset_rule = spec.reset
        self.obs = spec.obs
        kind = (spec.encoder or "segment") if self.obs == "pixels" else None
        latent = kind in ENCODERS and kind not in POSE_ENCODERS
        self.kind = spec.policy  # gpi, or a baseline (gpi.tasks.pusht.baselines)
        if self.kind != "gpi" and (latent or spec.policy_file):
            raise ValueError(
                f"policy {self.kind!r}: runs on states or pose encoders, no policy file"
            )
        if self.kind == "dp" and self.obs != "state":
            raise ValueError("policy 'dp': the state-based Diffusion Policy needs obs 'state'")
        self.record = spec.record
        extra = [str(p) for p in spec.extra_demos]
        if extra and (latent or self.kind == "dp"):
            raise ValueError("extra_demos: for GPI and kNN on states or pose encoders")
        self.demos = spec.demos
        generated = self.demos == "human+generated"
        if generated and (self.kind == "dp" or spec.policy_file):
            raise ValueError(
                "demos 'human+generated': for GPI and kNN fitted here (a policy file has "
                "its demos; dp was trained on its own)"
            )
        if latent and spec.demo_episodes is not None:
            raise ValueError(f"demo_episodes: a latent encoder ({kind}) uses all its demos")
        if spec.policy_file:
            if latent:
                raise ValueError(f"policy_file: a latent encoder ({kind}) builds its own policy")
            if spec.demo_episodes is not None:
                raise ValueError("demo_episodes: not with a policy file (its demos are fixed)")
            self.policy, self.config = load_policy_file(spec.policy_file)
            overrides = dict(spec.overrides or {})
            unknown = sorted(set(overrides) - REFIT_FREE)
            if unknown:
                raise ValueError(f"overrides: {unknown} are fixed by the fit (refit instead)")
            if overrides:  # recorded in the results through the config
                self.config = self.config.replace(**overrides)
                fitted = {**self.config.gpi.to_dict(), "stop_at_end": self.config.stop_at_end}
                self.policy.set_params(**{k: fitted[k] for k in POLICY_REFIT_FREE})
        else:
            self.config = PushTConfig.from_dict(spec.config)
            states, targets = load_pusht_lowdim(spec.data)
            states, targets = select_pusht_demos(states, targets, spec.demo_episodes)
        extra_states, extra_targets = load_extra_pusht_demos(extra, spec.extra_episodes)
        if generated:
            gen_states, gen_targets = load_pusht_generated()
            extra_states, extra_targets = gen_states + extra_states, gen_targets + extra_targets
        self.encoder = None
        if latent:
            estimator, folder = load_latent_encoder(kind, spec.checkpoint)
            latents = latent_database(estimator, folder, spec.data)
            if generated:  # drawn by the env's renderer, then encoded (cached)
                gen_latents = generated_latents(estimator, folder, extra_states)
                latents = np.concatenate([latents, gen_latents])
                states, targets = states + extra_states, targets + extra_targets
            self.policy = build_latent_policy(self.config, latents, states, targets)
            self.encoder = LatentObservationEncoder(estimator, self.n_envs)
        elif self.kind == "knn":
            states, targets = states + extra_states, targets + extra_targets
            self.policy = build_knn_policy(self.config, states, targets)
            self.n_demos = len(states)
        elif self.kind == "dp":
            if not spec.checkpoint:
                raise ValueError("policy 'dp': --checkpoint DIR (from `gpi baseline train dp`)")
            self.policy = DiffusionPolicy.load(spec.checkpoint, spec.sampler)
            self.n_demos = len(states)
        else:
            if not spec.policy_file:
                self.policy = build_pusht_policy(self.config, states, targets)
            if extra_states:
                add_pusht_demos(self.policy, self.config, extra_states, extra_targets)
        self.n_extra = len(extra_states)
        if kind is not None and not latent:
            self.encoder = PixelStateEncoder(load_encoder(kind, spec.checkpoint))
        self._env = self._ctl = None

    def _data_recorded(self) -> str:
        """Where the demos came from: a policy file's own record (a file written before
        it kept one says so), else --data (None: the embedded demos)."""
        if self.spec.policy_file:
            return self.policy.metadata_.get("data", "not recorded in the policy file")
        return self.spec.data or "embedded"

    def describe(self) -> dict:
        d = self._describe()
        if self.reset_rule != "dp":  # the dp rule is every other PushT protocol's
            d["result"] = {"reset_rule": "gym-pusht's own: env.reset(seed=s), as lerobot-eval"}
        if self.spec.io_dtype:
            d.setdefault("result", {})["io_dtype"] = self.spec.io_dtype
        return d

    def _describe(self) -> dict:
        encoder = None
        if self.encoder is not None:
            encoder = self.encoder.estimator.to_dict()
            if encoder["kind"] == "segment":
                encoder["calibration"] = "calibrate_segment_encoder(n_images=300, seed=0)"
            else:
                encoder["checkpoint"] = self.spec.checkpoint or "shipped"
                encoder["train_seconds"] = _train_seconds(encoder["kind"], self.spec.checkpoint)
        if self.kind != "gpi":
            return self._describe_baseline(encoder)
        return {
            "policy": {
                "name": "gpi",
                "obs": self.obs,
                "encoder": encoder,
                "preset": self.spec.preset,
                "config": self.config.to_dict(),
                "params": self.policy.get_config(),
                "policy_file": self.spec.policy_file,
                "data": self._data_recorded(),
                "demos": self.demos,
                "demo_episodes": self.spec.to_dict()["demo_episodes"],
                "extra_demos": list(self.spec.extra_demos),
                "extra_episodes": self.spec.extra_episodes,
                "n_demos": self.policy.demos_.n_episodes,
                "n_extra_demos": self.n_extra,
            },
            "n_demo_states": self.policy.demos_.n_states,
            "policy_bytes": self.policy.nbytes
            + (self.encoder.estimator.nbytes if self.encoder is not None else 0),
            "max_steps": MAX_STEPS,
        }

    def _describe_baseline(self, encoder) -> dict:
        p = self.policy
        if self.kind == "knn":
            name, params = "knn", {"k": p.k, "beta": p.beta, "distance_unit": p.unit_}
            n_states, parameters = int(p.states_.shape[0]), 0
        else:
            name = f"dp-{p.sampler}-{p.config.size}"
            params = {**p.config.to_dict(), "sampler": p.sampler}
            n_states, parameters = None, p.parameters
        return {
            "policy": {
                "name": name,
                "obs": self.obs,
                "encoder": encoder,
                "config": self.config.to_dict(),
                "params": params,
                "checkpoint": self.spec.checkpoint if self.kind == "dp" else None,
                "data": self._data_recorded(),
                "demos": self.demos,
                "extra_demos": list(self.spec.extra_demos),
                "n_demos": self.n_demos,
                "parameters": parameters,
                "epochs": getattr(p, "trained_epochs", None),
                "train_seconds": getattr(p, "train_seconds", None),
            },
            "n_demo_states": n_states,
            "policy_bytes": p.nbytes
            + (self.encoder.estimator.nbytes if self.encoder is not None else 0),
            "max_steps": MAX_STEPS,
        }

    def _controller(self):
        if self.kind == "knn":
            ctl = KNNController(self.policy, self.config, n_envs=self.n_envs)
        elif self.kind == "dp":
            ctl = DPController(self.policy, n_envs=self.n_envs)
        else:
            ctl = PushTController(self.policy, self.config, n_envs=self.n_envs)
        # the encoder is part of the policy step (timed with it)
        return ctl if self.encoder is None else ObservationWrapper(ctl, self.encoder)

    def episode_env(self) -> PushTEpisodeEnv:
        if self._env is None:  # in the worker, at its first jobs
            self._env = PushTEpisodeEnv(self.obs, self.n_envs, self.reset_rule, self.record,
                                        self.spec.io_dtype)  # fmt: skip
        return self._env

    def episode_controller(self):
        if self._ctl is None:
            self._ctl = self._controller()
        return self._ctl


class PushTEpisodeEnv(GymEpisodeEnv):
    """B gym-pusht envs stepped together: the generic `GymEpisodeEnv` with PushT's reset
    rule ("dp": the Diffusion Policy protocol's initial state of the seed, passed as
    reset_to_state; "env": gym-pusht's own `reset(seed=s)`), success gym-pusht's
    `is_success` (which ends the episode, as does truncation), `record`: the env
    states, actions and 96×96 renders before each action (artifacts), and frames with
    the followed demo drawn."""

    def __init__(self, obs: str, n_envs: int, reset_rule: str, record: tuple = (),
                 io_dtype: str | None = None):  # fmt: skip
        self.obs = obs
        super().__init__(
            lambda: make_env(obs),
            n_envs,
            reset_options=dp_reset_options if reset_rule == "dp" else None,
            success=SuccessDecl("info", "is_success"),
            record=record,
            trace=_record,
            frame_fn=_frame,
            fps=10,
            video_prefix="pusht_",
            io_dtype=io_dtype,
        )


def _record(trace: dict, env, action: np.ndarray) -> None:
    """Append the env's state (the replay buffer's [agent xy, block xy, angle mod 2π],
    whatever the observation type), the action and the 96×96 render to `trace`."""
    if "states" in trace:
        angle = env.block.angle % (2 * np.pi)
        trace["states"].append(np.r_[tuple(env.agent.position), tuple(env.block.position), angle])
    if "actions" in trace:
        trace["actions"].append(np.array(action, dtype=np.float64))
    if "images" in trace:
        trace["images"].append(env._render(visualize=False))


def _train_seconds(kind: str, checkpoint: str | None) -> float | None:
    """Training time recorded in an encoder checkpoint's config.json (for PCA: its
    backbone's training plus the fit)."""
    shipped = {"pose": DEFAULT_POSE_CHECKPOINT, **DEFAULT_CHECKPOINTS}
    folder = checkpoint or shipped_checkpoint(shipped[kind])
    try:
        meta = json.loads((Path(folder) / "config.json").read_text())
    except (OSError, ValueError):
        return None
    return meta.get("train_seconds")


def _frame(env, ctl, action, i: int = 0) -> np.ndarray:
    """Env i's frame with the demo that weighed most: its agent path around κ mapped to
    the world at the current block pose (orange line, `GPIController.demo_path`), its
    number and κ (top left); its top demo's agent point (orange ring, `explain_last`)
    and the target (red cross)."""
    import cv2

    img = np.ascontiguousarray(env.render())
    scale = img.shape[0] / WORKSPACE
    inner = getattr(ctl, "controller", ctl)  # under an encoder (ObservationWrapper)
    path = inner.demo_path(i) if hasattr(inner, "demo_path") else None
    if path is not None:
        pts = np.round(path["path"][:, :2] * scale).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, (255, 170, 60), 2, cv2.LINE_AA)
        label = f"demo {path['demo']} t={path['index']:.0f} w={path['weight']:.2f}"
        cv2.putText(img, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 140, 0), 1)
    last = ctl.explain_last(i)
    demo_pt = None if last is None else last.get("world_point")
    if demo_pt is not None:
        c = tuple(int(v) for v in np.round(demo_pt * scale))
        cv2.circle(img, c, 9, (255, 140, 0), 2)
    if action is not None:
        c = tuple(int(v) for v in np.round(np.asarray(action).reshape(2) * scale))
        cv2.drawMarker(img, c, (220, 40, 40), cv2.MARKER_CROSS, 14, 2)
    return img
