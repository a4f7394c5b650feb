"""GPI under LeRobot's policy interface: `select_action(batch)`, `reset()`,
`save_pretrained(dir)` / `from_pretrained(dir)` (config.json + policy.npz, no pickle).

The policy is gpi's, unchanged: a `gpi fit --data` file acts on the dataset's
state keys concatenated (its metadata names them); PushT (a `gpi fit pusht`
file, or task "pusht") reads the agent position and the block pose from the
keypoints or the image (`gpi.tasks.pusht.lerobot`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_policy_gpi.configuration_gpi import GPIConfig

POLICY_FILE = "policy.npz"


def _load_gpi(config: GPIConfig):
    """('data' | 'pusht', the gpi controller) for the config."""
    if config.policy_file:
        from gpi.policy import GPIPolicy

        meta = GPIPolicy.load(config.policy_file).metadata_
        if meta.get("kind") == "data":
            from gpi.fit import DataPolicy

            return "data", DataPolicy.load(config.policy_file)
        if meta.get("task") == "pusht":
            from gpi.tasks.pusht.lerobot import PushTFromLeRobot

            return "pusht", PushTFromLeRobot(config.policy_file)
        raise ValueError(
            f"policy.policy_file: {config.policy_file} is neither a `gpi fit --data` "
            "nor a `gpi fit pusht` policy"
        )
    from gpi.tasks.pusht.lerobot import PushTFromLeRobot

    return "pusht", PushTFromLeRobot(None)


class GPIPolicy(PreTrainedPolicy):
    config_class = GPIConfig
    name = "gpi"

    def __init__(self, config: GPIConfig, dataset_stats=None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        self.kind, self.gpi = _load_gpi(config)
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
        arrays = self._numpy(batch)
        if self.kind == "pusht":
            action = self.gpi.act(arrays)
        else:
            keys = self.gpi.meta["state_keys"]
            missing = [k for k in keys if k not in arrays]
            if missing:
                raise ValueError(
                    f"batch: no {missing} (the policy's state keys {keys}); it has {sorted(arrays)}"
                )
            n = len(arrays[keys[0]])
            state = np.concatenate(
                [np.asarray(arrays[k], np.float64).reshape(n, -1) for k in keys], axis=1
            )
            action = self.gpi.act(state)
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
                from gpi.io import atomic_copy

                # a temp file beside it, then a rename: an interrupted save leaves
                # the old policy.npz or none, never half of one
                atomic_copy(self.config.policy_file, target)
        else:  # task pusht from the embedded demos: write the fitted policy
            from gpi.tasks.pusht.config import save_policy_file

            save_policy_file(target, self.gpi.policy, self.gpi.config)
        original = self.config.policy_file
        self.config.policy_file = POLICY_FILE  # relative: the folder can move
        try:
            self.config._save_pretrained(save_directory)
        finally:
            self.config.policy_file = original
        # lerobot-eval --policy.path=DIR loads the processors from the folder too
        from lerobot_policy_gpi.processor_gpi import make_gpi_pre_post_processors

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
