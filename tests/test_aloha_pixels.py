"""ALOHA's image policy (issue 18): the action CNN, its demo database, the embedding
weight chosen on validation episodes, and GPI over joints + embedding.

Needs torch (the `vision` extra) and h5py, not gym-aloha: the env runs in
tests/test_aloha_task.py."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import FakeClock

torch = pytest.importorskip("torch")
pytest.importorskip("safetensors")
pytest.importorskip("h5py")

from gpi.data.aloha import write_aloha_episode  # noqa: E402
from gpi.data.registry import DemoSet  # noqa: E402
from gpi.encoders.aloha_action import (  # noqa: E402
    DATABASE_FILE,
    AlohaActionConfig,
    AlohaActionEncoder,
    downsample,
    read_embedding_database,
    train_aloha_action_encoder,
    write_embedding_database,
)
from gpi.tasks.aloha.policy import AlohaConfig, AlohaGPI, select_embed_weight  # noqa: E402


def _square_images(pos: np.ndarray) -> np.ndarray:
    """(T, 240, 320, 3) frames, dark but for a bright 40×40 square whose left edge is at
    column pos (the 'cube' the action depends on)."""
    T = len(pos)
    img = np.full((T, 240, 320, 3), 30, np.uint8)
    for t, p in enumerate(pos.astype(int)):
        img[t, 100:140, p : p + 40] = 220
    return img


@pytest.fixture(scope="module")
def image_demos(tmp_path_factory):
    """6 episodes; joints and action are functions of the square's position: the image
    alone tells the action."""
    out = tmp_path_factory.mktemp("aloha_img") / "tc"
    rng = np.random.default_rng(0)
    for i in range(6):
        T = 20
        pos = rng.uniform(0, 280, T)
        qpos = np.outer(pos / 280.0, np.linspace(0.5, 1.5, 14))
        action = qpos + 0.05
        write_aloha_episode(out / f"episode_{i}.hdf5", qpos, action, env_state=np.zeros((T, 7)),
                            images={"top": _square_images(pos)},
                            attrs={"task": "transfer-cube", "seed": 12_000_000 + i})  # fmt: skip
    return out


def test_downsample_averages_two_by_two_blocks_and_names_bad_frames():
    f = np.zeros((240, 320, 3), np.uint8)
    f[0, 0], f[0, 1], f[1, 0], f[1, 1] = 4, 8, 0, 0  # mean 3
    d = downsample(f)
    assert d.shape == (120, 160, 3) and d.dtype == np.uint8
    assert d[0, 0, 0] == 3 and d[0, 1, 0] == 0
    with pytest.raises(ValueError, match="240, 320, 3"):
        downsample(np.zeros((96, 96, 3), np.uint8))
    with pytest.raises(ValueError, match="uint8"):
        downsample(np.zeros((240, 320, 3), np.float32))


@pytest.fixture(scope="module")
def trained(image_demos, tmp_path_factory):
    cfg = AlohaActionConfig(epochs=12, lr=1e-3, batch_size=16, val_fraction=0.2)
    out = tmp_path_factory.mktemp("aloha_enc") / "enc"
    meta = train_aloha_action_encoder(image_demos, out, cfg, progress=False,
                                      task="transfer-cube")  # fmt: skip
    return out, meta, cfg


def test_training_learns_the_action_from_the_image_and_writes_a_safe_database(
    image_demos, trained, tmp_path
):
    out, meta, cfg = trained
    assert meta["epoch"] == 12 and "stopped" not in meta
    assert len(meta["val_episodes"]) == 1  # split by episode
    # the held-out episode's actions are predicted from the square far better than by
    # the initial network
    assert meta["history"][-1]["val_loss"] < 0.5 * meta["initial"]["val_loss"]
    assert {p.name for p in out.iterdir()} >= {"model.safetensors", "config.json", "loss.png",
                                               DATABASE_FILE}  # fmt: skip
    enc = AlohaActionEncoder.load(out)
    demos = read_embedding_database(out)
    assert demos.n_episodes == 6 and demos.observations[0].shape == (20, 28)
    from gpi.data.aloha import read_aloha

    ep = read_aloha(image_demos / "episode_2.hdf5", image_keys=("observations/images/top",))
    frames = ep.extras["observations/images/top"][0]
    # the database holds [qpos, the encoder's embedding of each frame] and the actions
    np.testing.assert_allclose(demos.observations[2][:, 14:], enc.embed(frames), atol=1e-4)
    np.testing.assert_allclose(demos.observations[2][:, :14], ep.observations[0], atol=1e-6)
    np.testing.assert_allclose(demos.actions[2], ep.actions[0], atol=1e-6)
    assert enc.embed(frames[0]).shape == (14,)
    with pytest.raises(ValueError, match="uint8"):
        enc.embed(frames.astype(np.float32))
    with pytest.raises(ValueError, match="holds \\['transfer-cube'\\] episodes"):
        train_aloha_action_encoder(image_demos, tmp_path / "e2", cfg, progress=False,
                                   task="insertion")  # fmt: skip


def test_a_time_budget_stops_after_the_epoch_that_passes_it(image_demos, tmp_path):
    cfg = AlohaActionConfig(epochs=5, batch_size=64)
    meta = train_aloha_action_encoder(image_demos, tmp_path / "enc", cfg, progress=False,
                                      time_budget_s=0.0)  # fmt: skip
    assert meta["epoch"] == 1 and "after epoch 1 of 5" in meta["stopped"]
    saved = json.loads((tmp_path / "enc" / "config.json").read_text())
    assert saved["epoch"] == 1 and saved["stopped"] == meta["stopped"]
    assert (tmp_path / "enc" / DATABASE_FILE).exists()


def test_database_errors_are_named(tmp_path):
    with pytest.raises(ValueError, match="no database.safetensors"):
        read_embedding_database(tmp_path)
    q = np.zeros((10, 14))
    write_embedding_database(tmp_path, q, q, q, [4, 12])  # ends past the states
    with pytest.raises(ValueError, match="do not split 10 states"):
        read_embedding_database(tmp_path)


def _two_families(T=40):
    """Four demos with the same joint path; two (family A) command +0.2 on joint 0,
    two (family B) −0.2. The embedding (the predicted action) tells them apart."""
    t = np.linspace(0, 1, T)
    q = np.zeros((T, 14))
    q[:, 1] = t
    obs, acts = [], []
    for sign in (1, 1, -1, -1):
        a = q.copy()
        a[:, 0] += 0.2 * sign
        e = a + 0.01 * sign  # the embedding: the action, as the CNN predicts it
        obs.append(np.hstack([q, e]))
        acts.append(a)
    return DemoSet(observations=obs, actions=acts, format="test", path="-")


def test_the_embedding_resolves_demos_the_joints_cannot_tell_apart():
    """Same joints, opposite commands: without the embedding (w = 0) the nearest demo
    may be of the other family; with it the command follows the family the image
    shows, and the validation selection prefers a positive weight."""
    demos = _two_families()
    sel = select_embed_weight("transfer-cube", demos, val_episodes=[1, 3],
                              config=AlohaConfig().replace(horizon=10))  # fmt: skip
    errs = dict(zip(sel["weights"], sel["mean_offset_error_rad"]))
    assert sel["chosen"] > 0 and errs[sel["chosen"]] < 1e-6 < errs[0.0]
    pol = AlohaGPI("transfer-cube", AlohaConfig().replace(horizon=1, embed_weight=1.0), "pixels")
    pol.fit(demos)
    for fam, ep in ((1, 1), (-1, 3)):
        x = demos.observations[ep][20]
        pol.reset()
        a = pol.act(x)
        assert np.sign(a[0]) == fam and abs(a[0] - 0.2 * fam) < 1e-3
    with pytest.raises(ValueError, match="proper subset"):
        select_embed_weight("transfer-cube", demos, val_episodes=[0, 1, 2, 3])
    with pytest.raises(ValueError, match="needs 28"):
        AlohaGPI("transfer-cube", obs="pixels").fit(
            DemoSet(observations=[np.zeros((5, 21))], actions=[np.zeros((5, 14))],
                    format="t", path="-"))  # fmt: skip
    with pytest.raises(ValueError, match="obs: expected one of"):
        AlohaGPI("transfer-cube", obs="rgb")


def test_cli_trains_the_encoder_and_records_the_embedding_weight(image_demos, tmp_path, capsys):
    from gpi.cli import main

    out = tmp_path / "enc"
    argv = ["train", "encoder", "aloha", "--task", "transfer-cube", "--data", str(image_demos),
            "--out", str(out), "--epochs", "1", "--quiet"]  # fmt: skip
    assert main(argv) == 0
    meta = json.loads((out / "config.json").read_text())
    sel = meta["embed_weight_selection"]
    assert sel["chosen"] in sel["weights"] and sel["horizon"] == 100
    assert "embedding weight" in capsys.readouterr().out
    # the options of one task are refused for the other, with the reason
    assert main(["train", "encoder", "pusht", "--task", "insertion", "--out", str(tmp_path)]) == 2
    assert "only for `gpi train encoder aloha`" in capsys.readouterr().err
    assert main(["train", "encoder", "aloha", "--out", str(tmp_path / "x")]) == 2
    assert "--task transfer-cube|insertion" in capsys.readouterr().err


def test_bench_times_the_runners_call_and_counts_the_policys_memory(
    image_demos, trained, monkeypatch
):
    import gpi.bench.engine
    from gpi.bench.aloha import run_aloha_pixel_bench
    from gpi.tasks.aloha.policy import load_pixel_policy

    clock = FakeClock()
    monkeypatch.setattr(gpi.bench.engine, "time", clock)
    enc, data = {"transfer-cube": str(trained[0])}, {"transfer-cube": str(image_demos)}
    r = run_aloha_pixel_bench(enc, data, calls=15, log=lambda *_: None)
    row = r["rows"][0]
    assert row["n_demo_states"] == 120 and row["horizon"] == 100
    # exactly `calls` timed calls of the policy, then `calls` of the CNN (the warm-up
    # untimed), their percentiles reported in ms
    assert r["calls"] == 15 and clock.reads == 2 * (15 + 15)
    act_us, cnn_us = 4.0 * np.arange(15) + 1, 4.0 * np.arange(15, 30) + 1
    assert row["act_p50_ms"] == pytest.approx(np.percentile(act_us, 50) / 1e3, rel=1e-6)
    assert row["act_p99_ms"] == pytest.approx(np.percentile(act_us, 99) / 1e3, rel=1e-6)
    assert row["cnn_p50_ms"] == pytest.approx(np.percentile(cnn_us, 50) / 1e3, rel=1e-6)
    assert row["cnn_bytes"] == AlohaActionEncoder.load(trained[0]).nbytes > 0
    _, policy, _ = load_pixel_policy("transfer-cube", trained[0])
    assert row["gpi_bytes"] == policy.nbytes > 120 * 4  # the policy the bench timed
    assert r["targets"] == {"act_ms": 7.0, "memory_mb": 140.0}
