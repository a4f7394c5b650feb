"""The plugin inside LeRobot 0.4.4 (run in .venv-lerobot: `make lerobot-check`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.import_utils import register_third_party_plugins

register_third_party_plugins()  # as lerobot-eval does: imports lerobot_policy_gpi


def _pusht_batch(obs_type: str, n: int = 3, seed: int = 0) -> tuple[dict, np.ndarray]:
    """A batch as LeRobot's PushT env wrapper gives it, from gym-pusht itself."""
    import gym_pusht  # noqa: F401
    import gymnasium as gym
    from lerobot.envs.utils import preprocess_observation

    env = gym.make("gym_pusht/PushT-v0", obs_type=obs_type)
    obs, states = [], []
    for i in range(n):
        o, _ = env.reset(seed=seed + i)
        u = env.unwrapped
        obs.append(o)
        states.append(np.r_[u.agent.position, u.block.position, u.block.angle])
    env.close()
    stacked = {k: np.stack([o[k] for o in obs]) for k in obs[0]}
    return preprocess_observation(stacked), np.array(states)


def test_lerobot_finds_the_config_the_policy_and_the_processors():
    assert "gpi" in PreTrainedConfig.get_known_choices()
    cls = get_policy_class("gpi")
    assert cls.__name__ == "GPIPolicy" and cls.__module__ == "lerobot_policy_gpi.modeling_gpi"
    cfg = PreTrainedConfig.get_choice_class("gpi")(task="pusht")
    pre, post = make_pre_post_processors(cfg)
    assert pre is not None and post is not None


def test_an_unfitted_gpi_is_refused():
    with pytest.raises(ValueError, match="acts from demonstrations"):
        PreTrainedConfig.get_choice_class("gpi")()


@pytest.mark.parametrize("obs_type", ["environment_state_agent_pos", "pixels_agent_pos"])
def test_select_action_on_lerobot_pusht_batches(obs_type):
    cfg = PreTrainedConfig.get_choice_class("gpi")(task="pusht")
    policy = get_policy_class("gpi")(cfg)
    batch, states = _pusht_batch(obs_type)
    a = policy.select_action(batch)
    assert a.shape == (3, 2) and a.dtype == torch.float32
    # the state GPI read: the agent exactly, the block from keypoints or pixels
    x = policy.gpi.state({k: v.numpy() for k, v in batch.items()})
    np.testing.assert_allclose(x[:, :2], states[:, :2], atol=1e-3)
    tol = 1e-3 if obs_type.startswith("environment") else 8.0  # px: the segment encoder
    np.testing.assert_allclose(x[:, 2:4], states[:, 2:4], atol=tol)


def test_save_pretrained_and_from_pretrained_act_the_same(tmp_path):
    cfg = PreTrainedConfig.get_choice_class("gpi")(task="pusht")
    policy = get_policy_class("gpi")(cfg)
    policy.save_pretrained(tmp_path / "gpi_pusht")
    assert (tmp_path / "gpi_pusht" / "config.json").is_file()
    assert (tmp_path / "gpi_pusht" / "policy.npz").is_file()
    back = get_policy_class("gpi").from_pretrained(tmp_path / "gpi_pusht")
    # as lerobot-eval --policy.path=DIR loads it: the config, then the processors
    cfg_back = PreTrainedConfig.from_pretrained(tmp_path / "gpi_pusht")
    assert cfg_back.type == "gpi" and cfg_back.policy_file == "policy.npz"
    pre, post = make_pre_post_processors(
        cfg_back,
        pretrained_path=str(tmp_path / "gpi_pusht"),
        preprocessor_overrides={
            "device_processor": {"device": "cpu"},
            "rename_observations_processor": {"rename_map": {}},
        },
    )
    assert pre is not None and post is not None
    batch, _ = _pusht_batch("environment_state_agent_pos")
    policy.reset()
    back.reset()
    torch.testing.assert_close(policy.select_action(batch), back.select_action(batch))


def test_the_policy_is_built_on_the_compiled_kernels_as_gpi_eval_is(monkeypatch):
    """lerobot-eval scores the plugin: its policy is fitted inside `compiled_answers`,
    so "auto" waits for the kernels' one compile rather than answering on the numpy
    path (whose rounding can end an episode otherwise), and the setting is restored."""
    import os

    import lerobot_policy_gpi.modeling_gpi as modeling

    from gpi.search.program import AUTO_WAITS_ENV

    seen = []
    real = modeling._load_gpi

    def spy(config):
        seen.append(os.environ.get(AUTO_WAITS_ENV))
        return real(config)

    monkeypatch.delenv(AUTO_WAITS_ENV, raising=False)
    monkeypatch.setattr(modeling, "_load_gpi", spy)
    get_policy_class("gpi")(PreTrainedConfig.get_choice_class("gpi")(task="pusht"))
    assert seen == ["1"] and AUTO_WAITS_ENV not in os.environ
