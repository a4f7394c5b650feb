"""GPI under LeRobot's policy interface: `select_action(batch)`, `reset()`,
`save_pretrained(dir)` / `from_pretrained(dir)` (config.json + policy.npz, no pickle).

The policy is gpi's one controller, unchanged: a `gpi fit --data [--spec]` file is
`gpi.load`'s controller, its declaration reading the state parts from the batch's
keys (frames, runtime and all); PushT (a `gpi fit pusht` file, or task "pusht": the
project's default policy for the observation, as `gpi eval pusht` runs it) reads the
agent position and the block pose from the keypoints or the image
(`gpi.tasks.pusht.lerobot`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy

from gpi.declared import POLICY_KIND, controller_of
from gpi.io import atomic_copy
from gpi.policy import GPIPolicy as _GPIPolicyFile
from gpi.search.program import compiled_answers
from gpi.tasks.pusht.config import save_policy_file
from gpi.tasks.pusht.lerobot import PushTFromLeRobot
from lerobot_policy_gpi.configuration_gpi import GPIConfig
from lerobot_policy_gpi.processor_gpi import make_gpi_pre_post_processors

POLICY_FILE = "policy.npz"


class _Declared:
    """A declared task's GPI controller (`gpi.declared.controller_of`) on LeRobot
    batches: the declaration reads its state parts from the batch's keys; the
    controller follows the batch size."""

    def __init__(self, controller):
        self.controller = controller

    def reset(self) -> None:
        self.controller.reset()

    def act(self, arrays: dict) -> np.ndarray:
        n = self.controller.adapter_.n_rows(arrays)
        if self.controller.n_envs != n:
            self.controller.resize(n)
            self.controller.reset()
        return self.controller.act(arrays)


def _load_gpi(config: GPIConfig):
    """The gpi controller for the config: a declared task's file (`gpi fit --data`), a
    `gpi fit pusht` file, or task "pusht" (the project's default PushT policy)."""
    if config.policy_file:  # read once, then dispatched on what it holds
        policy = _GPIPolicyFile.load(config.policy_file)
        meta = policy.metadata_
        if meta.get("kind") == POLICY_KIND:
            return _Declared(controller_of(policy, config.policy_file))
        if meta.get("task") == "pusht":
            return PushTFromLeRobot(config.policy_file, policy=policy)
        raise ValueError(
            f"policy.policy_file: {config.policy_file} is neither a `gpi fit --data` "
            "nor a `gpi fit pusht` policy"
        )
    # the default policy of the observation the env gives (keypoints or the image)
    return PushTFromLeRobot(None, pixels="observation.image" in (config.input_features or {}))


class GPIPolicy(PreTrainedPolicy):
    config_class = GPIConfig
    name = "gpi"

    def __init__(self, config: GPIConfig, dataset_stats=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        # lerobot-eval scores it: built on the compiled kernels, as `gpi eval` is
        with compiled_answers():
            self.gpi = _load_gpi(config)
        # LeRobot moves policies with .to(device) and reads the device off a parameter
        self.register_buffer("_device_anchor", torch.zeros(1), persistent=False)

    def get_optim_params(self) -> dict:
        return {}

    def reset(self) -> None:
        self.gpi.reset()

    def forward(self, batch):
        raise NotImplementedError("GPI needs no training: fit it with `gpi fit`")

    def _numpy(self, batch: dict) -> dict:
        return {
            k: v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v
            for k, v in batch.items()
        }

    @torch.no_grad()
    def select_action(self, batch: dict, **kwargs) -> torch.Tensor:
        action = self.gpi.act(self._numpy(batch))
        return torch.as_tensor(
            np.asarray(action), dtype=torch.float32, device=self._device_anchor.device
        )

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict, **kwargs) -> torch.Tensor:
        return self.select_action(batch)[:, None]

    # -- saving: config.json + the npz --------------------------------------------------
    def _save_pretrained(self, save_directory: Path) -> None:
        save_directory = Path(save_directory)
        target = save_directory / POLICY_FILE
        if self.config.policy_file:
            if Path(self.config.policy_file).resolve() != target.resolve():
                # a temp file beside it, then a rename: an interrupted save leaves
                # the old policy.npz or none, never half of one
                atomic_copy(self.config.policy_file, target)
        else:  # task pusht from the embedded demos: write the fitted policy
            save_policy_file(target, self.gpi.policy, self.gpi.config)
        original = self.config.policy_file
        self.config.policy_file = POLICY_FILE  # relative: the folder can move
        try:
            self.config._save_pretrained(save_directory)
        finally:
            self.config.policy_file = original
        # lerobot-eval --policy.path=DIR loads the processors from the folder too
        for pipeline in make_gpi_pre_post_processors(self.config):
            pipeline.save_pretrained(save_directory)

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: GPIConfig | None = None, **kwargs):
        folder = Path(pretrained_name_or_path)
        if not folder.is_dir():
            raise ValueError(
                f"{folder}: a GPI policy is a local folder with config.json and "
                f"{POLICY_FILE} (save_pretrained writes one)"
            )
        if config is None:  # the registry's loader: it reads "type" and picks GPIConfig
            from lerobot.configs.policies import PreTrainedConfig

            config = PreTrainedConfig.from_pretrained(folder)
            if not isinstance(config, GPIConfig):
                raise ValueError(f"{folder}: config.json is a {config.type!r} policy, not gpi")
        if config.policy_file and not Path(config.policy_file).is_absolute():
            config.policy_file = str(folder / config.policy_file)
        if not config.policy_file or not Path(config.policy_file).is_file():
            raise ValueError(f"{folder}: no {POLICY_FILE}")
        policy = cls(config, **{k: v for k, v in kwargs.items() if k == "dataset_stats"})
        policy.eval()
        return policy
