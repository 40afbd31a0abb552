"""Gesture VQ-VAE: shapes, normaliser, codebook EMA/init/restart, training, inference and checkpoints."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline.contract import FRAMES_PER_WINDOW, POSE_DIM
from pipeline.encoders.gesture_vqvae import (
    SIGNATURE_REPEATS,
    EMACodebook,
    GestureVQVAE,
    VQVAEConfig,
    code_signatures,
    decode_codes,
    encode_takes,
    fit_normalizer,
    signatures_as_features,
    state_for_checkpoint,
    train_vqvae,
    trained_from_checkpoint,
    window_batches,
    window_plan,
)

TINY = dataclasses.replace(VQVAEConfig.small(), n_codes=32, code_dim=16, width=32, window=32, stride=16,
                           batch_size=16, steps=80, lr=2e-3, seed=3)


def smooth_rotations(n_frames: int, seed: int) -> np.ndarray:
    """(F, 135) float32: 15 joints' axis-angle vectors driven by 4 slow shared sinusoids, like a body."""
    body = np.random.default_rng(0)  # one skeleton for every take; the seed picks the movement
    mixing, rest = body.normal(0, 0.25, size=(4, 45)), body.normal(0, 0.2, size=45)
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None] / 60.0
    latent = np.sin(2 * np.pi * rng.uniform(0.3, 1.5, size=4) * t + rng.uniform(0, 2 * np.pi, size=4))
    rotvec = latent @ mixing + rest
    mats = Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_matrix()
    return mats.reshape(n_frames, POSE_DIM).astype(np.float32)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Run this module single-threaded (as test_phase_pae.py): its tiny batches trained 2x slower with a second
    thread on a shared 2-core box (8 s against 3.5 s for `trained`), and gain little from one on an idle box."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def takes() -> list[np.ndarray]:
    return [smooth_rotations(n, seed) for n, seed in ((900, 1), (1203, 2), (650, 3))]


@pytest.fixture(scope="module")
def trained(takes):
    return train_vqvae(takes, TINY, log_every=20)


# ---------------------------------------------------------------- config and data

def test_config_profiles_and_dict_round_trip():
    paper = VQVAEConfig.paper()
    assert (paper.n_codes, paper.code_dim, paper.width) == (512, 512, 512)
    assert (paper.window, paper.stride, paper.batch_size) == (240, 32, 256)
    assert paper.lr == 3e-5 and paper.betas == (0.5, 0.999) and paper.commit_weight == 0.02
    assert paper.decay == 0.99 and paper.dead_threshold == 1.0
    small = VQVAEConfig.small()
    assert small.window % 8 == 0 and small.steps <= 1500 and small.width <= 128
    for cfg in (paper, small, TINY):
        d = cfg.to_dict()
        assert all(isinstance(v, (int, float, str, list)) for v in d.values())
        assert VQVAEConfig.from_dict(d) == cfg
    with pytest.raises(ValueError, match="unknown"):
        VQVAEConfig.from_dict({**paper.to_dict(), "bogus": 1})
    with pytest.raises(ValueError, match="multiple of 8"):
        VQVAEConfig(window=60)
    # the released definitions by default; the earlier ones one field away
    assert (paper.encode_scope, paper.signature_space) == ("window", "normalised")
    with pytest.raises(ValueError, match="encode_scope"):
        VQVAEConfig(encode_scope="halo")
    with pytest.raises(ValueError, match="signature_space"):
        VQVAEConfig(signature_space="raw")


def test_stored_config_without_the_fields_restores_the_earlier_behaviour():
    stored = {k: v for k, v in TINY.to_dict().items() if k not in ("encode_scope", "signature_space")}
    old = VQVAEConfig.from_dict(stored)
    assert (old.encode_scope, old.signature_space) == ("take", "features")
    assert old == dataclasses.replace(TINY, encode_scope="take", signature_space="features")


def test_normalizer_matches_numpy_and_clips_std():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(50, POSE_DIM)), rng.normal(2.0, 3.0, size=(70, POSE_DIM))
    a[:, 5] = b[:, 5] = 0.25  # constant feature
    a[:, 7], b[:, 7] = 0.0, 1e-4  # near-constant feature
    mean, std = fit_normalizer([a.astype(np.float32), b.astype(np.float32)])
    both = np.concatenate([a, b])
    assert mean.dtype == std.dtype == np.float32 and mean.shape == std.shape == (POSE_DIM,)
    np.testing.assert_allclose(mean, both.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, np.maximum(both.std(0), 0.01), rtol=1e-5)
    assert std[5] == pytest.approx(0.01) and std[7] == pytest.approx(0.01)


def test_window_batches_are_the_strided_slices():
    rng = np.random.default_rng(1)
    a, short, b = (rng.normal(size=(n, POSE_DIM)).astype(np.float32) for n in (100, 20, 64))
    w = window_batches([a, short, b], window=32, stride=16)
    expected = [a[s : s + 32] for s in range(0, 69, 16)] + [b[s : s + 32] for s in range(0, 33, 16)]
    assert w.shape == (len(expected), 32, POSE_DIM) and w.dtype == np.float32
    np.testing.assert_array_equal(w, np.stack(expected))
    assert window_batches([short], 32, 16).shape == (0, 32, POSE_DIM)


# ---------------------------------------------------------------- model and codebook

def test_encode_decode_shapes():
    torch.manual_seed(0)
    model = GestureVQVAE(TINY).eval()
    x = torch.randn(3, 70, POSE_DIM)  # 70 is not a multiple of 8: floor(70/8) = 8 codes
    codes = model.encode(x)
    assert codes.shape == (3, 8) and codes.dtype == torch.long
    assert model.decode(codes).shape == (3, 64, POSE_DIM)
    recon, losses = model(x[:, :64])
    assert recon.shape == (3, 64, POSE_DIM)
    assert {"loss", "recon", "commit", "vel", "acc"} <= set(losses)
    assert model.codebook.shape == (TINY.n_codes, TINY.code_dim)


@pytest.mark.parametrize("batch", [16, 2])  # 16 x 4 = 64 latents >= 32 codes; 2 x 4 = 8 < 32 (with replacement)
def test_codebook_initialised_from_first_batch(batch):
    torch.manual_seed(1)
    model = GestureVQVAE(TINY).train()
    x = torch.randn(batch, 32, POSE_DIM)
    assert not bool(model.quantizer.initialised)
    model(x)
    with torch.no_grad():
        z = model.encode_latents(x).reshape(-1, TINY.code_dim)
    assert bool(model.quantizer.initialised)
    nearest = torch.cdist(model.codebook, z, compute_mode="donot_use_mm_for_euclid_dist").min(1).values
    assert torch.allclose(nearest, torch.zeros_like(nearest), atol=1e-5)
    if len(z) >= TINY.n_codes:  # a subset without replacement: all codes distinct
        assert len(torch.unique(model.codebook, dim=0)) == TINY.n_codes


def _codebook(embedding: list[list[float]], count: list[float], decay: float, threshold: float) -> EMACodebook:
    e = torch.tensor(embedding)
    q = EMACodebook(len(e), e.shape[1], decay=decay, dead_threshold=threshold)
    q.embedding.copy_(e)
    q.ema_count.copy_(torch.tensor(count))
    q.ema_sum.copy_(e * q.ema_count[:, None])
    q.initialised.fill_(True)
    return q.train()


def test_ema_moves_used_code_toward_its_vectors():
    q = _codebook([[0.0, 0.0], [10.0, 10.0], [-10.0, 10.0]], [4.0, 4.0, 4.0], decay=0.9, threshold=0.0)
    z = torch.tensor([[1.0, 1.0], [1.2, 0.8], [0.8, 1.2], [1.0, 1.0]])
    target = z.mean(0)
    before = (q.embedding[0] - target).norm()
    _, idx, _ = q(z)
    assert (idx == 0).all()
    after = (q.embedding[0] - target).norm()
    assert after < before
    # count 0.9*4 + 0.1*4 = 4, sum 0.9*0 + 0.1*z.sum(): code 0 moves a tenth of the way
    torch.testing.assert_close(q.embedding[0], 0.1 * target, rtol=1e-3, atol=1e-4)
    torch.testing.assert_close(q.embedding[1], torch.tensor([10.0, 10.0]), rtol=1e-3, atol=1e-4)  # unused: stays
    assert q.ema_count[0] == pytest.approx(4.0) and q.ema_count[1] == pytest.approx(3.6)


def test_dead_codes_restart_from_batch_vectors():
    torch.manual_seed(2)
    q = _codebook([[0.0, 0.0], [50.0, 50.0], [-50.0, 50.0], [0.0, -50.0]], [20.0, 1.0, 1.0, 30.0],
                  decay=0.99, threshold=1.0)
    z = torch.randn(64, 2) * 0.1
    q(z)
    assert q.last_restarts == 2  # codes 1, 2: unused, their usage decays below 1.0; code 3 still has credit
    nearest = torch.cdist(q.embedding[1:3], z, compute_mode="donot_use_mm_for_euclid_dist").min(1).values
    assert torch.allclose(nearest, torch.zeros(2), atol=1e-6)
    assert torch.allclose(q.ema_count[1:3], torch.ones(2))
    torch.testing.assert_close(q.embedding[3], torch.tensor([0.0, -50.0]), rtol=1e-4, atol=1e-3)
    q.eval()
    frozen = q.embedding.clone()
    q(torch.randn(8, 2))
    assert torch.equal(q.embedding, frozen)  # no updates outside training


# ---------------------------------------------------------------- training

def test_training_reduces_loss_and_reports_metrics(trained, takes):
    loss = np.array(trained.history["loss"])
    assert len(loss) == TINY.steps and all(len(v) == TINY.steps for v in trained.history.values())
    assert loss[-10:].mean() < 0.92 * loss[:10].mean()
    recon = np.array(trained.history["recon"])
    assert recon[-10:].mean() < 0.92 * recon[:10].mean()
    m = trained.metrics
    baseline = np.mean([np.abs(trained.normalise(t)).mean() for t in takes])  # predicting the mean pose
    assert 0 < m["recon_l1"] < 0.92 * baseline and m["recon_l1_features"] > 0
    assert 1 <= m["codes_used"] <= TINY.n_codes and 1.0 <= m["perplexity"] <= TINY.n_codes
    assert m["codebook_usage"] == pytest.approx(m["codes_used"] / TINY.n_codes)
    assert not trained.model.training


def test_training_is_deterministic_and_leaves_global_rng(takes):
    cfg = dataclasses.replace(TINY, steps=6)
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    seen: list[int] = []
    a = train_vqvae(takes, cfg, log_every=3, callback=lambda step, means: seen.append(step))
    assert torch.equal(torch.random.get_rng_state(), state)
    assert seen == [3, 6]
    b = train_vqvae(takes, cfg)
    c = train_vqvae(takes, dataclasses.replace(cfg, seed=cfg.seed + 1))
    assert a.history == b.history and a.history != c.history
    sa, sb = a.model.state_dict(), b.model.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)


def test_too_short_takes_are_rejected():
    with pytest.raises(ValueError, match="full window"):
        train_vqvae([smooth_rotations(20, 0)], TINY)


# ---------------------------------------------------------------- inference

def test_take_scope_equals_model_encode_of_the_whole_take(trained, takes):
    long_take = smooth_rotations(2005, 9)
    tiny_take = smooth_rotations(5, 10)
    all_takes = [*takes, long_take, tiny_take]
    # chunk_frames=256 cuts the long takes into overlapping chunks; the default encodes most whole
    for codes in (encode_takes(trained, all_takes, chunk_frames=256, batch_frames=2000, scope="take"),
                  encode_takes(trained, all_takes, scope="take")):
        assert [len(c) for c in codes] == [len(t) // 8 for t in all_takes]
        for take, c in zip(all_takes[:-1], codes[:-1]):
            x = torch.from_numpy(trained.normalise(take[: len(take) // 8 * 8]))[None]
            with torch.no_grad():
                expected = trained.model.encode(x)[0].numpy()
            np.testing.assert_array_equal(c, expected)
        assert codes[-1].shape == (0,) and codes[-1].dtype == np.int64


def test_window_plan_by_hand():
    # 560 frames: windows at 0 and 240, and the tail (80 frames) from the last 240 frames, 320 .. 559
    starts, win, pos = window_plan(560, 240)
    assert starts.tolist() == [0, 240, 320]
    assert win.tolist() == [0] * 30 + [1] * 30 + [2] * 10
    assert pos.tolist() == list(range(30)) * 2 + list(range(20, 30))
    starts, win, pos = window_plan(480, 240)  # no tail
    assert starts.tolist() == [0, 240] and win.tolist() == [0] * 30 + [1] * 30
    with pytest.raises(ValueError):
        window_plan(232, 240)


def _encode_alone(trained, frames: np.ndarray) -> np.ndarray:
    """Codes of one normalised stretch of frames, encoded on its own (as released, one window at a time)."""
    with torch.no_grad():
        return trained.model.encode(torch.from_numpy(trained.normalise(frames))[None])[0].numpy()


def test_window_scope_encodes_each_window_on_its_own(trained):
    assert FRAMES_PER_WINDOW == 240
    take = smooth_rotations(1125, 9)  # 1120 frames in whole codes: 4 windows and a 160-frame tail
    short, tiny = smooth_rotations(101, 11), smooth_rotations(5, 10)
    # the tail's 20 codes are the last of the take's last 240 frames, 880 .. 1119, encoded alone
    by_hand = np.concatenate([_encode_alone(trained, take[s : s + 240]) for s in range(0, 960, 240)]
                             + [_encode_alone(trained, take[880:1120])[-20:]])
    # several passes (batch_frames 500: two windows each) or one: the same codes
    for codes in (encode_takes(trained, [take, short, tiny], batch_frames=500), encode_takes(trained, [take])):
        assert len(codes[0]) == 140
        np.testing.assert_array_equal(codes[0], by_hand)
    codes = encode_takes(trained, [take, short, tiny])
    np.testing.assert_array_equal(codes[1], _encode_alone(trained, short[:96]))  # shorter than a window: whole
    assert codes[2].shape == (0,) and codes[2].dtype == np.int64
    # the halo path sees across window edges, which the model never did in training: other codes
    assert (encode_takes(trained, [take], scope="take")[0] != codes[0]).any()


def test_window_codes_depend_on_their_own_window_only(trained):
    take = smooth_rotations(720, 4)
    changed = take.copy()
    changed[240:480] = smooth_rotations(240, 5)  # another movement in the middle window
    a, b = encode_takes(trained, [take, changed])
    np.testing.assert_array_equal(a[:30], b[:30])
    np.testing.assert_array_equal(a[60:], b[60:])
    assert (a[30:60] != b[30:60]).any()
    # the whole-take path lets the change leak into the neighbouring windows' codes
    a, b = encode_takes(trained, [take, changed], scope="take")
    assert (a[:30] != b[:30]).any() or (a[60:] != b[60:]).any()


def test_receptive_field_fits_the_chunk_context():
    # encode_takes keeps 256 frames of context around each chunk; a code must not see further
    torch.manual_seed(0)
    model = GestureVQVAE(TINY)
    x = torch.randn(1, 1024, POSE_DIM, requires_grad=True)
    model.encode_latents(x)[0, 64].sum().backward()
    seen = (x.grad[0].abs().sum(1) > 0).nonzero().flatten()
    first, last = 64 * 8, 64 * 8 + 7
    assert first - seen.min().item() <= 256 and seen.max().item() - last <= 256
    assert first - seen.min().item() > 128  # the context is needed, not an arbitrary margin


def test_decode_codes_denormalises(trained):
    codes = np.array([0, 3, 3, 7, 1])
    frames = decode_codes(trained, codes)
    assert frames.shape == (40, POSE_DIM) and frames.dtype == np.float32
    with torch.no_grad():
        norm = trained.model.decode(torch.from_numpy(codes)[None])[0].numpy()
    np.testing.assert_allclose(frames, norm * trained.std + trained.mean, rtol=1e-5, atol=1e-6)
    # the normaliser is undone: output lives on the scale of rotation-matrix entries
    assert np.abs(frames.mean(0) - trained.mean).max() < 5 * trained.std.max()
    with pytest.raises(ValueError):
        decode_codes(trained, np.array([TINY.n_codes]))


def test_signatures_are_the_normalised_mean_of_decoded_constant_codes(trained):
    sig = code_signatures(trained)
    assert SIGNATURE_REPEATS == 30
    assert sig.shape == (TINY.n_codes, POSE_DIM) and sig.dtype == np.float32
    # by hand: each code vector repeated 30 times through the decoder, averaged over time, never de-normalised
    with torch.no_grad():
        q = trained.model.codebook[:, :, None].expand(-1, -1, 30)  # (codes, code_dim, 30)
        hand = trained.model.decoder(q).mean(-1).numpy()  # (codes, D), model units
    np.testing.assert_allclose(sig, hand, rtol=1e-4, atol=1e-5)
    # the de-normalised space is one option away, and converts back
    slow = np.stack([decode_codes(trained, np.full(30, k)).mean(0) for k in range(TINY.n_codes)])
    feats = code_signatures(trained, space="features")
    np.testing.assert_allclose(feats, slow, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(signatures_as_features(trained, sig), feats, rtol=1e-5, atol=1e-6)
    old = dataclasses.replace(trained, config=dataclasses.replace(trained.config, signature_space="features"))
    np.testing.assert_array_equal(code_signatures(old), feats)
    np.testing.assert_array_equal(signatures_as_features(old, feats), feats)


def test_checkpoint_round_trip_weights_only(trained, takes, tmp_path):
    path = tmp_path / "vqvae.pt"
    torch.save(state_for_checkpoint(trained), path)
    restored = trained_from_checkpoint(torch.load(path, weights_only=True))
    assert restored.config == trained.config and restored.history == trained.history
    assert restored.metrics == trained.metrics
    np.testing.assert_array_equal(restored.mean, trained.mean)
    np.testing.assert_array_equal(restored.std, trained.std)
    for a, b in zip(encode_takes(restored, takes), encode_takes(trained, takes)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(code_signatures(restored), code_signatures(trained))
    with pytest.raises(ValueError, match="checkpoint"):
        trained_from_checkpoint({"state_dict": {}})
