"""PushT from pixels through latents: env frames, VAE, frozen features + PCA, the
latent database, and the latent policy in the env loop."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("gym_pusht")

from gpi.encoders.pca import frame_windows  # noqa: E402
from gpi.tasks.pusht import frame_check, render_states  # noqa: E402

ZARR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "pusht"
ZARR = ZARR / "pusht_cchi_v7_replay.zarr"
needs_data = pytest.mark.skipif(not ZARR.exists(), reason="needs ../shared/data/pusht")


@needs_data
def test_the_env_renders_the_demos_own_frames():
    # the encoders train on the stored frames and run on env renders: they must agree
    check = frame_check(ZARR, n_frames=60, seed=1)
    assert check["mean_abs_diff"] < 0.5  # of 255, per pixel channel
    assert check["worst_frame_mean_abs_diff"] < 1.0
    assert check["frac_channels_off_by_more_than_8"] < 0.01  # anti-aliased edges only


def test_render_states_draws_the_requested_pose_exactly():
    from gpi.encoders.segment import SegmentPoseEstimator  # noqa: F401
    from gpi.tasks.pusht import pusht_renders

    # the block of a reset_to_state render can move; render_states draws it where asked
    images, poses = pusht_renders(4, seed=7)
    states = np.c_[np.full((4, 2), 30.0), poses]  # agent in a corner, off the block
    again = render_states(states)
    assert again.dtype == np.uint8 and again.shape == (4, 96, 96, 3)
    assert np.abs(again.astype(int) - images.astype(int)).mean() < 2.0


def test_frame_windows_stay_inside_each_episode():
    w = frame_windows(7, np.array([3, 7]), 2)
    assert w.tolist() == [[0, 0], [0, 1], [1, 2], [3, 3], [3, 4], [4, 5], [5, 6]]
    assert frame_windows(3, np.array([3]), 1).tolist() == [[0], [1], [2]]
    with pytest.raises(ValueError, match="episode_ends"):
        frame_windows(8, np.array([3, 7]), 2)


def tiny_replay(tmp_path, n=96, episodes=8):
    from test_encoders import tiny_replay as make

    return make(tmp_path, n=n, episodes=episodes)


def test_vae_shapes_training_save_load_and_bad_input(tmp_path):
    pytest.importorskip("torch")
    from gpi.encoders.vae import VAEConfig, VAEEncoder, train_vae

    data = tiny_replay(tmp_path, n=160, episodes=8)
    cfg = VAEConfig(latent_dim=6, channels=(8, 8, 16, 16), epochs=1, batch_size=16, lr=1e-3)
    out = tmp_path / "vae"
    meta = train_vae(data, out, cfg, progress=False)
    # one epoch lowers the negative ELBO on the held-out episodes
    assert meta["history"][0]["val_loss"] < meta["initial"]["val_loss"]
    for name in ("model.safetensors", "optimizer.safetensors", "config.json", "loss.png"):
        assert (out / name).exists(), name
    enc = VAEEncoder.load(out)
    images = np.random.default_rng(0).integers(0, 256, (5, 96, 96, 3), dtype=np.uint8)
    z = enc.encode(images)
    assert z.shape == (5, 6) and z.dtype == np.float32
    assert enc.encode(images[0]).shape == (6,)
    # save → load → the same latents; embed on 1-frame windows is encode
    np.testing.assert_array_equal(VAEEncoder.load(out).encode(images), z)
    np.testing.assert_array_equal(enc.embed(images[:, None]), z)
    # resume continues the record
    meta = train_vae(
        data, out, VAEConfig(**{**cfg.__dict__, "epochs": 2}), resume=True, progress=False
    )
    assert [h["epoch"] for h in meta["history"]] == [1, 2]
    with pytest.raises(ValueError, match="uint8"):
        enc.encode(images.astype(np.float32))
    with pytest.raises(ValueError, match=r"\(B, 96, 96, 3\)"):
        enc.encode(images[:, :64, :64])
    with pytest.raises(ValueError, match="kind 'vae', expected 'pose'"):
        from gpi.encoders.pose_cnn import PoseEncoder

        PoseEncoder.load(out)


def _tiny_pose(tmp_path, data):
    from gpi.encoders.pose_cnn import PoseConfig, PoseEncoder, train_pose_encoder

    cfg = PoseConfig(channels=(8, 8, 8, 8), hidden=(16,), epochs=1, batch_size=16)
    train_pose_encoder(data, tmp_path / "pose", cfg, progress=False)
    return PoseEncoder.load(tmp_path / "pose")


def test_pca_encoder_windows_save_load_and_errors(tmp_path):
    pytest.importorskip("torch")
    pytest.importorskip("sklearn")
    from gpi.encoders.pca import FeaturePCAEncoder, file_sha256
    from gpi.encoders.training import load_pusht_images

    data = tiny_replay(tmp_path, n=96, episodes=4)
    backbone = _tiny_pose(tmp_path, data)
    images, _, _, ends = load_pusht_images(data)
    enc = FeaturePCAEncoder(backbone, window=2, n_components=5).fit(images, ends)
    demo = enc.demo_latents()
    assert demo.shape == (96, 5) and demo.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(demo, axis=1), 1.0, rtol=1e-5)  # L2-normalised
    # the fit's latents are the windows' embeddings: frame t-1 then t, within episodes
    w = frame_windows(96, ends, 2)
    np.testing.assert_allclose(enc.embed(images[w[:10]]), demo[:10], atol=1e-5)
    sha = file_sha256(tmp_path / "pose" / "model.safetensors")
    enc.save(tmp_path / "pca", sha)
    again = FeaturePCAEncoder.load(tmp_path / "pca", backbone, sha)
    np.testing.assert_array_equal(again.embed(images[w[:10]]), enc.embed(images[w[:10]]))
    with pytest.raises(ValueError, match="another backbone"):
        FeaturePCAEncoder.load(tmp_path / "pca", backbone, "0" * 64)
    with pytest.raises(ValueError, match=r"windows: expected \(B, 2"):
        enc.embed(images[:3])
    with pytest.raises(ValueError, match="uint8"):
        enc.embed(images[w[:2]].astype(np.float64))


def test_latent_database_is_computed_once_and_follows_the_encoder(tmp_path):
    pytest.importorskip("torch")
    from gpi.encoders.vae import VAEConfig, VAEEncoder, train_vae
    from gpi.tasks.pusht.latent import latent_database

    data = tiny_replay(tmp_path, n=64, episodes=4)
    out = tmp_path / "vae"
    cfg = VAEConfig(latent_dim=3, channels=(4, 4, 8, 8), epochs=1, batch_size=16)
    train_vae(data, out, cfg, progress=False)
    enc = VAEEncoder.load(out)
    z = latent_database(enc, out, data)
    assert z.shape == (64, 3) and (out / "latents.npz").exists()
    stamp = (out / "latents.npz").stat().st_mtime_ns
    # stored: read back, not recomputed (no images needed)
    np.testing.assert_array_equal(latent_database(enc, out, data="/nonexistent.zarr"), z)
    assert (out / "latents.npz").stat().st_mtime_ns == stamp
    # new weights: the stored latents no longer match and are rebuilt
    train_vae(data, out, VAEConfig(**{**cfg.__dict__, "epochs": 2}), resume=True, progress=False)
    z2 = latent_database(VAEEncoder.load(out), out, data)
    assert not np.array_equal(z2, z)


@needs_data
def test_runtime_windows_match_the_demo_database():
    # what the policy sees at run time is what the database holds for the same frames
    pytest.importorskip("torch")
    from gpi.data.replay import _open_group
    from gpi.tasks.pusht.latent import LatentObservationEncoder, load_latent_encoder

    enc, folder = load_latent_encoder("pca")
    with np.load(folder / "latents.npz") as f:
        db, ends = f["latents"], f["episode_ends"]
    g = _open_group(ZARR)  # the first two episodes' frames only
    images = np.rint(g["data/img"][: ends[1]]).astype(np.uint8)
    agent = np.asarray(g["data/state"][: ends[1], 0:2], np.float64)
    obs_enc = LatentObservationEncoder(enc, n_envs=1)
    obs_enc.reset([0])
    for t in range(6):
        x = obs_enc({"pixels": images[t], "agent_pos": agent[t]})
        np.testing.assert_allclose(x[:2], agent[t])
        np.testing.assert_allclose(x[2:], db[t], atol=1e-4)
    # a reset starts a new window: the next episode's first frame, repeated
    obs_enc.reset([0])
    t0 = ends[0]
    x = obs_enc({"pixels": images[t0], "agent_pos": agent[t0]})
    np.testing.assert_allclose(x[2:], db[t0], atol=1e-4)


@pytest.mark.parametrize("encoder", ["vae", "pca"])
def test_the_latent_pixels_policy_runs_a_short_episode(encoder):
    pytest.importorskip("torch")
    from gpi.tasks.pusht import PUSHT_PRESETS
    from gpi.tasks.pusht.runner import PushTEpisodeRunner

    spec = {
        "config": PUSHT_PRESETS["latent"].to_dict(),
        "obs": "pixels",
        "encoder": encoder,
        "envs": 2,
    }
    runner = PushTEpisodeRunner(spec)
    out = runner.run_batch([(100000, 0, None), (100001, 0, None)], max_steps=12)
    assert [e["steps"] for e in out["episodes"]] == [12, 12]
    desc = runner.describe()
    assert desc["policy"]["encoder"]["kind"] == encoder
    assert desc["policy_bytes"] < 44e6
    with pytest.raises(ValueError, match="absolute"):
        PushTEpisodeRunner({**spec, "config": PUSHT_PRESETS["tuned"].to_dict()})


def test_generated_states_get_the_latents_of_their_renders_once(tmp_path, monkeypatch):
    # the generated set has states only: its latents are the encoder on the env's own
    # drawing of each state, windows kept inside each episode, computed once
    pytest.importorskip("torch")
    import gpi.tasks.pusht.latent as latent
    from gpi.data.pusht import load_pusht_generated

    monkeypatch.setenv("GPI_DATA_DIR", str(tmp_path))
    enc, folder = latent.load_latent_encoder("pca")  # window 2: crosses no episode
    states = [s[:n] for s, n in zip(load_pusht_generated()[0][:3], (4, 1, 5))]
    z = latent.generated_latents(enc, folder, states)
    assert z.shape == (10, enc.dim) and z.dtype == np.float32
    frames = render_states(np.concatenate(states))
    w = frame_windows(10, np.array([4, 5, 10]), enc.window)
    np.testing.assert_allclose(z, enc.embed(frames[w]), atol=1e-5)
    assert w[4].tolist() == [4, 4] and w[5].tolist() == [5, 5]  # episodes' first frames

    def no_render(*a, **k):
        raise AssertionError("rendered again")

    monkeypatch.setattr(latent, "render_states", no_render)
    np.testing.assert_array_equal(latent.generated_latents(enc, folder, states), z)
    with pytest.raises(AssertionError, match="rendered again"):  # another set: recomputed
        latent.generated_latents(enc, folder, states[:2])
