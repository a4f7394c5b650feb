"""One PushT GPI policy: its configuration, the presets, building and saving it."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from gpi.control import GPIParams, TaskConfig
from gpi.frames import frame_name
from gpi.metrics import StateMetric
from gpi.policy import GPIPolicy
from gpi.runtime import RuntimeOptions
from gpi.spec import TaskSpec, shipped_declaration
from gpi.tasks.pusht.adapter import FRAMES, WORKSPACE, PushTAdapter, pusht_metric

__all__ = [
    "PushTConfig",
    "PUSHT_PRESETS",
    "build_pusht_policy",
    "add_pusht_demos",
    "select_pusht_demos",
    "gpi_policy",
    "load_policy_file",
    "pusht_config_of",
    "pusht_config_of_declaration",
    "save_policy_file",
]


def _pusht_gpi() -> GPIParams:
    # noise σ is given in normalised units (the paper's 0.1 → 0.001): 1 unit = 512 px
    return GPIParams(k=3, lambda2=0.5, runtime=RuntimeOptions(noise_scale=WORKSPACE))


@dataclass(frozen=True)
class PushTConfig(TaskConfig):
    """One PushT GPI policy: adapter frame, metric weights, and GPI's parameters
    (`gpi`: k, β, λ, projection, backend and the runtime options)."""

    frame: str = "object"  # `gpi.frames`' names; "relative" / "absolute" are read too
    w_agent: float = 1.0
    w_block: float = 1.0
    w_angle: float = 1.0
    # pixels through a latent encoder (gpi.tasks.pusht.latent): the cosine term's weight
    w_latent: float = 1.0
    # True: progression is zero at a demo's last state. The PushT demos end on
    # success, mid-push; False keeps their last commanded offset.
    stop_at_end: bool = True
    gpi: GPIParams = field(default_factory=_pusht_gpi)

    def __post_init__(self):
        object.__setattr__(self, "frame", frame_name(self.frame, FRAMES))
        if self.frame == "relative-action" and self.gpi.runtime.smoothing < 1.0:
            raise ValueError(
                "smoothing: the relative-action frame composes its own world actions "
                "after the runtime; use the object or world frame to smooth"
            )
        for name in ("w_agent", "w_block", "w_angle", "w_latent"):
            v = getattr(self, name)
            # said as given (the metric divides by 512 px or π: a message about the scaled
            # weight names a number nobody typed)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not (math.isfinite(v) and v > 0)
            ):
                raise ValueError(f"{name}: expected a finite weight > 0, got {v!r}")

    @classmethod
    def from_dict(cls, d: dict) -> PushTConfig:
        """`to_dict`'s output, or the flat form earlier files wrote (k, β, … and
        "runtime" at the top); unknown keys are an error naming them."""
        try:
            return cls().replace(**dict(d))
        except ValueError as e:
            raise ValueError(f"pusht config: {e}") from None


def build_pusht_policy(
    config: PushTConfig, states: list[np.ndarray], targets: list[np.ndarray]
) -> GPIPolicy:
    """Fit the GPI policy for `config` on PushT demos (env states and target actions)."""
    adapter = PushTAdapter(config.frame)
    feats, vels = adapter.demos(states, targets)
    metric = pusht_metric(config.w_agent, config.w_block, config.w_angle)
    return gpi_policy(config, metric).fit(feats, vels)


def add_pusht_demos(
    policy: GPIPolicy, config: PushTConfig, states: list[np.ndarray], targets: list[np.ndarray]
) -> GPIPolicy:
    """Append PushT demos to a fitted policy (`GPIPolicy.add`: nothing is refitted; the
    distance unit measured on the first demos is kept)."""
    feats, vels = PushTAdapter(config.frame).demos(states, targets)
    return policy.add(feats, vels)


def select_pusht_demos(
    states: list[np.ndarray], targets: list[np.ndarray], episodes
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The demos at episode indices `episodes` (None: all), with a clear error."""
    if episodes is None:
        return states, targets
    idx = [int(i) for i in episodes]
    bad = [i for i in idx if not 0 <= i < len(states)]
    if bad or not idx or len(set(idx)) != len(idx):
        raise ValueError(
            f"demo_episodes: expected distinct indices in 0..{len(states) - 1}, got "
            f"{bad[:5] if bad else ('none' if not idx else 'repeated indices')}"
        )
    return [states[i] for i in idx], [targets[i] for i in idx]


def gpi_policy(config: PushTConfig, metric: StateMetric) -> GPIPolicy:
    """The (unfitted) GPI policy of `config` over `metric`, the agent actuated."""
    return config.gpi.policy(metric, [0, 1], stop_at_end=config.stop_at_end)


def load_policy_file(path) -> tuple[GPIPolicy, PushTConfig]:
    """A policy saved by `gpi fit pusht` (GPI policy + its PushT config)."""
    policy = GPIPolicy.load(path)
    return policy, pusht_config_of(policy, path)


def pusht_config_of(policy: GPIPolicy, path) -> PushTConfig:
    """The PushT config a loaded `gpi fit pusht` policy carries (`path`: for the error)."""
    meta = policy.metadata_
    if meta.get("task") != "pusht" or "config" not in meta:
        raise ValueError(f"{path}: not a PushT policy file (no pusht config inside)")
    return PushTConfig.from_dict(meta["config"])


def save_policy_file(
    path, policy: GPIPolicy, config: PushTConfig, data=None, extra_demos=()
) -> None:
    """`policy` with its PushT config, and where its demos came from (`data`: a path,
    None for the embedded ones; `extra_demos`), recorded in every result it gives."""
    policy.save(path, metadata={
        "task": "pusht", "config": config.to_dict(),
        "data": str(data) if data is not None else "embedded",
        "extra_demos": [str(p) for p in extra_demos],
    })  # fmt: skip


# Presets. "default": the core defaults in the block frame. "tuned": the choice
# of `gpi sweep pusht` on the tune seeds, copied verbatim from its record
# (docs/sweeps/pusht_tune.json → pusht_tuned.json in gpi/tasks), read when first used.
# "human": the default for the human demos (`_human_preset`). "generated": tuned, for
# the human + generated demos. "paper": the paper's own
# settings (`_paper_preset`). "latent": pixels through a latent encoder.
def _tuned_preset() -> PushTConfig:
    text = resources.files("gpi.tasks").joinpath("pusht_tuned.json").read_text()
    return PushTConfig.from_dict(json.loads(text)["chosen"])


def _latent_preset() -> PushTConfig:
    # latent encoders (appendices C.3, C.4): the closest demo, λ1 = λ2 = 1, the pair
    # just used left out at the next step (the paper's), and the latent's weight
    # against the agent's chosen on tune seeds (docs/sweeps/pusht_latent_tune.json)
    return PushTConfig().replace(
        frame="world",
        w_latent=0.1,
        k=1,
        lambda1=1.0,
        lambda2=1.0,
        projection="sample",
        stop_at_end=False,
        suppress_steps=1,
    )


def pusht_config_of_declaration(spec: TaskSpec) -> PushTConfig:
    """The PushT config a PushT declaration says: its frame, the metric's weights on
    the agent, the block's position and its angle, GPI's parameters and stop_at_end."""
    weights = {}
    for t in spec.metric:
        key = t.part if t.part == "agent" else f"{t.part}.{t.coords}"
        weights[key] = t.weight
    known = {"agent", "block.position", "block.angle"}
    if set(weights) != known:
        raise ValueError(f"{spec.name}: a PushT declaration weighs {sorted(known)}, got "
                         f"{sorted(weights)}")  # fmt: skip
    return PushTConfig(frame=spec.frame.kind, w_agent=weights["agent"],
                       w_block=weights["block.position"], w_angle=weights["block.angle"],
                       stop_at_end=spec.stop_at_end, gpi=spec.gpi)  # fmt: skip


def _declared_preset(file: str) -> PushTConfig:
    return pusht_config_of_declaration(shipped_declaration("gpi.tasks.pusht", file))


def _human_preset() -> PushTConfig:
    """The default for the 206 human demos (`gpi eval pusht --demos human`, and from
    pixels), as spec.toml declares it: `gpi tune`'s optimum from a new user's
    declaration (docs/sweeps/pusht_declared_tuned.toml: the block frame, weights
    1 / 1 / 1, K = 5, β = 3, λ1 = 2, λ2 = 1, stop_at_end, suppression 4; 91% on the
    tune seeds) with commitment to the dominant demo (`commit_margin` 0.2 demo steps:
    94% on the tune seeds, the best of the composition study's candidates there,
    docs/sweeps/pusht_composition_human_tune.json; the `tuned` preset: 70%)."""
    return _declared_preset("spec.toml")


def _generated_preset() -> PushTConfig:
    """The preset for the human + generated demos (`--demos human+generated`), as
    generated.toml declares it: the tuned preset with progression stopped at a
    demo's last state. Every demo ends at success, mid-push, and with 881 of them a
    query near the goal is often nearest to a demo's end: the tuned preset (chosen on
    the 206 human demos) replays the last push there, which carries the block past
    the goal, and the pusher circles it. Chosen on the tune seeds among one-field
    changes (docs/sweeps/pusht_generated_candidates.json); then, among them again,
    `stationary_tol` 0.5: a demo's still stretches give their last command (98%
    against 94% on the tune seeds, docs/sweeps/pusht_generated_onefield.json)."""
    return _declared_preset("generated.toml")


# the authors' decay ×0.995 per step is the geometric annealing 0.1 → 0.001 over
# log(0.01) / log(0.995) = 918.7 steps (σ stays above 0.02 in a 300-step episode)
PAPER_NOISE_STEPS = int(round(math.log(0.01) / math.log(0.995)))


def _paper_preset() -> PushTConfig:
    """The paper's PushT (state) settings, each field with its source:

    - frame "object": the agent in the block frame, for the distance too (the
      paper's text, appendix C.1; the authors' code moves only the actions: the
      `relative-action` frame);
    - weights 1 / 1 / 1 on agent, block and angle (appendix C.1);
    - k = 3 nearest demonstrations (the authors' default, which there are the
      nearest *states*; here the nearest demos, as the method section says);
    - β = 1 per median demo step, softmax weighting (neither text nor code gives a
      temperature; the code weights by inverse distance: `weighting`);
    - λ1 = λ2 = 1 (appendix C.1); projection "sample": κ is the nearest demo state
      (the authors' code, Algorithm 1);
    - horizon H = 1 (the main text); no smoothing;
    - query noise on the agent, σ 0.1 → 0.001 decayed ×0.995 per step, in units of
      256 px (appendix C.1's 0.1 → 0.001; the code's scaling of 512 px to 2);
    - every (demo, state) pair used is left out for the rest of the episode
      (suppression M = 300 steps, gym-pusht's limit);
    - stop_at_end True (not in the paper: ours, the PushT demos end mid-push);
    - the 206 human demonstrations (the caller's data; the default)."""
    return PushTConfig().replace(
        frame="object",
        w_agent=1.0,
        w_block=1.0,
        w_angle=1.0,
        k=3,
        beta=1.0,
        weighting="softmax",
        lambda1=1.0,
        lambda2=1.0,
        projection="sample",
        horizon=1,
        smoothing=1.0,
        noise_start=0.1,
        noise_end=0.001,
        noise_steps=PAPER_NOISE_STEPS,
        noise_scale=WORKSPACE / 2,
        noise_on="actuated",
        suppress_steps=300,
        stop_at_end=True,
    )


class _Presets(Mapping):
    """name → PushTConfig, each built (and the tuned record read) when first asked for."""

    _makers = {
        "default": PushTConfig,
        "tuned": _tuned_preset,
        "human": _human_preset,
        "generated": _generated_preset,
        "paper": _paper_preset,
        "latent": _latent_preset,
    }

    def __init__(self):
        self._made: dict[str, PushTConfig] = {}

    def __getitem__(self, name: str) -> PushTConfig:
        if name not in self._makers:
            raise KeyError(name)
        if name not in self._made:
            self._made[name] = self._makers[name]()
        return self._made[name]

    def __iter__(self):
        return iter(self._makers)

    def __len__(self) -> int:
        return len(self._makers)


PUSHT_PRESETS: Mapping[str, PushTConfig] = _Presets()
