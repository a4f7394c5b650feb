"""The LeRobot config of GPI: which demonstrations or policy file it acts from."""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamConfig

TASKS = ("pusht",)


@PreTrainedConfig.register_subclass("gpi")
@dataclass
class GPIConfig(PreTrainedConfig):
    """GPI needs no training; it acts from demonstrations.

    policy_file: a `gpi fit` policy (.npz): `gpi fit --data DATASET` (states named by
        the dataset's keys, e.g. observation.state) or `gpi fit pusht`;
    task: "pusht" — gpi's default PushT policy, as `gpi eval pusht` runs it (from the
        keypoints: the human and generated demonstrations; from the image: the human ones)
        (env obs_type environment_state_agent_pos: the block pose by a rigid fit of
        its keypoints; pixels_agent_pos: gpi's segment encoder).
    One of the two is required: an unfitted GPI has nothing to act from.
    """

    policy_file: str | None = None
    task: str | None = None
    n_obs_steps: int = 1
    # GPI reads raw env units: no normalisation (identity processors)
    normalization_mapping: dict | None = None

    def __post_init__(self):
        super().__post_init__()
        if self.normalization_mapping is None:
            self.normalization_mapping = {
                "VISUAL": NormalizationMode.IDENTITY,
                "STATE": NormalizationMode.IDENTITY,
                "ENV": NormalizationMode.IDENTITY,
                "ACTION": NormalizationMode.IDENTITY,
            }
        if self.task is not None and self.task not in TASKS:
            raise ValueError(f"policy.task: expected one of {TASKS}, got {self.task!r}")
        if self.policy_file is None and self.task is None:
            raise ValueError(
                "policy.type=gpi acts from demonstrations: give --policy.policy_file=FILE.npz "
                "(from `gpi fit --data DATASET` or `gpi fit pusht`) or --policy.task=pusht "
                "(gpi's default PushT policy), or --policy.path=DIR "
                "(a saved GPI policy)"
            )

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=0.0)  # nothing to train

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        if self.task == "pusht" and self.input_features:
            keys = set(self.input_features)
            if "observation.state" not in keys or not (
                "observation.environment_state" in keys or "observation.image" in keys
            ):
                raise ValueError(
                    "policy.task=pusht: needs observation.state (agent position) and "
                    "observation.environment_state (keypoints) or observation.image; "
                    f"the env gives {sorted(keys)}"
                )
