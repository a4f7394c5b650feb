"""ALOHA / ACT episode files: writer, reader, `load_demos` (issue 18)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from gpi.data import load_demos
from gpi.data.aloha import is_aloha, read_aloha, write_aloha_episode


def _episode(rng, T=12):
    qpos = rng.normal(size=(T, 14))
    return dict(qpos=qpos, action=qpos + 0.01, qvel=rng.normal(size=(T, 14)),
                env_state=rng.normal(size=(T, 7)),
                images={"top": rng.integers(0, 255, (T, 24, 32, 3), dtype=np.uint8)})  # fmt: skip


def test_written_episodes_read_back_in_act_layout_through_load_demos(tmp_path):
    rng = np.random.default_rng(0)
    eps = [_episode(rng, T) for T in (12, 9, 15)]
    for i, e in enumerate(eps):  # written out of order: read by episode number
        write_aloha_episode(tmp_path / f"episode_{[2, 0, 1][i]}.hdf5", **e,
                            attrs={"task": "transfer-cube", "seed": 12_000_000 + i})  # fmt: skip
    with h5py.File(tmp_path / "episode_0.hdf5", "r") as f:  # ACT's own names
        assert f.attrs["sim"]
        assert f["/observations/qpos"].shape == (9, 14) and f["/action"].shape == (9, 14)
        top = f["/observations/images/top"]
        assert top.compression == "gzip" and top.chunks == (1, 24, 32, 3)
    assert is_aloha(tmp_path) and is_aloha(tmp_path / "episode_1.hdf5")
    d = load_demos(tmp_path, image_keys=("observations/images/top",))
    assert d.format == "aloha" and d.n_episodes == 3
    order = [eps[1], eps[2], eps[0]]
    for got, want in zip(d.observations, order):
        np.testing.assert_array_equal(got, want["qpos"])
    np.testing.assert_array_equal(d.actions[0], order[0]["action"])
    np.testing.assert_array_equal(d.extras["observations/images/top"][2], order[2]["images"]["top"])
    assert d.info["attrs"][0]["task"] == "transfer-cube"
    both = read_aloha(tmp_path, state_keys=["observations/qpos", "observations/env_state"])
    assert both.observations[0].shape == (9, 21)
    np.testing.assert_array_equal(both.observations[0][:, 14:], order[0]["env_state"])


def test_bad_input_is_named_and_nothing_is_half_written(tmp_path):
    rng = np.random.default_rng(1)
    e = _episode(rng)
    with pytest.raises(ValueError, match="images\\['top'\\]"):
        write_aloha_episode(tmp_path / "episode_0.hdf5", e["qpos"], e["action"],
                            images={"top": e["images"]["top"][:3]})  # fmt: skip
    with pytest.raises(ValueError, match="action"):
        write_aloha_episode(tmp_path / "episode_0.hdf5", e["qpos"], e["action"][:5])
    assert list(tmp_path.iterdir()) == []  # no file, no temp file left
    write_aloha_episode(tmp_path / "episode_0.hdf5", e["qpos"], e["action"])
    with pytest.raises(ValueError, match="no dataset 'observations/env_state'"):
        read_aloha(tmp_path, state_keys=["observations/env_state"])
    assert not is_aloha(tmp_path / "missing")


def test_a_failed_generation_leaves_no_partial_folder(tmp_path, monkeypatch):
    """An error after some episodes are written removes the staging folder beside
    `out` too, not only the name asked for (no simulator: the expert is stubbed)."""
    import gpi.tasks.aloha.generate as generate
    from gpi.tasks.aloha.generate import generate_aloha_demos

    T, calls = 5, []

    def fake_actions(task, seed, style_rng=None):
        return np.zeros((T, 14)), 4.0

    def fake_replay(task, seed, actions, cameras=(), size=(240, 320)):
        calls.append(seed)
        if len(calls) == 2:
            raise RuntimeError("simulator died")
        z = np.zeros((T, 14))
        return {"qpos": z, "qvel": z, "env_state": np.zeros((T, 7)), "images": {},
                "reward": np.full(T, 4.0), "success": True}  # fmt: skip

    # the names generate uses (imported at its top)
    monkeypatch.setattr(generate, "scripted_joint_actions", fake_actions)
    monkeypatch.setattr(generate, "replay", fake_replay)
    with pytest.raises(RuntimeError, match="simulator died"):
        generate_aloha_demos("transfer-cube", tmp_path / "tc", (12_000_000, 12_000_004),
                             n_keep=3, cameras=(), progress=False)  # fmt: skip
    assert calls == [12_000_000, 12_000_001]
    assert list(tmp_path.iterdir()) == []  # neither `tc` nor a `.tc.*.partial` folder


def test_an_aloha_failure_is_the_first_stage_it_never_reached():
    from gpi.tasks.aloha.failures import aloha_failure_causes, failure_cause

    assert failure_cause("transfer-cube", {"success_touched": False}) == "never touched"
    stages = {"success_grasped": True, "success_contact": True, "success_inserted": False}
    assert failure_cause("insertion", stages) == "contact, never inserted"
    results = {"aloha_task": "transfer-cube", "per_episode": [
        {"seed": 1, "success": True, "success_touched": True, "success_lifted": True,
         "success_transferred": True},
        {"seed": 2, "success": False, "success_touched": True, "success_lifted": True,
         "success_transferred": False}]}  # fmt: skip
    out = aloha_failure_causes(results)
    assert out["n_failed"] == 1 and out["counts"] == {"lifted, never transferred": 1}
    with pytest.raises(ValueError, match="carry no stage flags"):
        aloha_failure_causes({"aloha_task": "insertion",
                              "per_episode": [{"seed": 3, "success": False}]})  # fmt: skip
