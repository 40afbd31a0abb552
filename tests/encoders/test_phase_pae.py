"""DeepPhase periodic autoencoder: FFT layer, released BatchNorm layers, training, batched vs naive encoding,
checkpoints (including ones written before the BatchNorm layers existed)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pipeline.encoders.phase_pae import (
    PAEConfig,
    PeriodicAutoencoder,
    TrainedPAE,
    encode_phase,
    encode_phase_naive,
    fft_parameters,
    fit_normalizer,
    same_conv1d,
    sliding_first_conv,
    state_for_checkpoint,
    train_pae,
    trained_from_checkpoint,
    velocity,
    window_times,
)

FPS = 60
FIELDS = ("phase", "frequency", "amplitude", "offset")
# Tiny training runs: enough to move the loss, short enough for the < 45 s budget.
FAST = dataclasses.replace(PAEConfig.small(), steps=60, restart_period=60, batch_size=16)

# PyTorch warns that 'same' padding with an even kernel copies the input; that is expected here.
pytestmark = pytest.mark.filterwarnings("ignore:Using padding='same'")


def make_take(n_frames: int, seed: int, freqs=(1.0, 1.5, 2.0, 3.0), noise: float = 0.05) -> np.ndarray:
    """(F, 135) float32: every feature a sum of two sinusoids from freqs (Hz) plus Gaussian noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)[:, None] / FPS
    out = np.zeros((n_frames, 135))
    for _ in range(2):
        f = rng.choice(freqs, size=135)
        out += rng.uniform(0.1, 0.5, 135) * np.sin(2 * np.pi * (f * t + rng.uniform(0, 1, 135)))
    out += rng.uniform(-1, 1, 135) + noise * rng.standard_normal(out.shape)
    return out.astype(np.float32)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Run this module single-threaded: on a shared 2-core box OpenMP spin-waiting made the small
    training batches ~5x slower with 2 threads, while uncontended the second thread gains < 2x."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def takes() -> list[np.ndarray]:
    return [make_take(1000, seed) for seed in range(3)]


@pytest.fixture(scope="module")
def trained(takes):
    return train_pae(takes, FAST)


def wrapped(d: np.ndarray) -> np.ndarray:
    """Phase differences in cycles wrapped to [-0.5, 0.5)."""
    return (d + 0.5) % 1.0 - 0.5


def assert_features_close(a, b, tol: float = 1e-5) -> None:
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, name
        if name == "phase":  # circular: +0.5 and -0.5 are the same phase
            assert np.abs(wrapped(x - y)).max() <= tol, name
        else:
            np.testing.assert_allclose(x, y, rtol=tol, atol=tol, err_msg=name)


# --- FFT layer -------------------------------------------------------------------------------


def test_fft_layer_on_bin_sinusoid_matches_hand_values():
    t = torch.arange(240, dtype=torch.float64) / FPS
    # 1 Hz over a 4 s window is exactly rfft bin 4, so the spectrum is one line.
    latent = (2.5 * torch.sin(2 * math.pi * 1.0 * t + 0.3) + 0.7)[None, None]
    f, a, b = fft_parameters(latent, FPS)
    assert f.item() == pytest.approx(1.0, abs=1e-6)
    assert a.item() == pytest.approx(2.5, rel=1e-6)  # 2 * sqrt((A T / 2)^2) / T
    assert b.item() == pytest.approx(0.7, abs=1e-9)


def test_fft_layer_off_bin_frequency_within_a_bin_and_offset_is_mean():
    t = torch.arange(240, dtype=torch.float32) / FPS
    latent = torch.stack([torch.sin(2 * math.pi * f * t) for f in (1.1, 2.3, 2.9)])[None] - 0.2
    f, a, b = fft_parameters(latent, FPS)
    bin_hz = FPS / 240
    np.testing.assert_allclose(f[0].numpy(), [1.1, 2.3, 2.9], atol=bin_hz)
    np.testing.assert_allclose(a[0].numpy(), 1.0, rtol=0.05)  # leakage moves power, Parseval keeps it
    np.testing.assert_allclose(b[0].numpy(), latent[0].mean(-1).numpy(), atol=1e-6)


def test_fft_layer_flat_latent_is_finite():
    f, a, b = fft_parameters(torch.full((2, 8, 240), 0.5), FPS)
    assert torch.isfinite(f).all() and torch.isfinite(a).all()
    assert torch.allclose(b, torch.tensor(0.5))


def test_window_times_are_centred_seconds():
    t = window_times(240, FPS)
    assert t.shape == (240,)
    assert t[0].item() == pytest.approx(-119.5 / FPS) and t[-1].item() == pytest.approx(119.5 / FPS)
    assert torch.allclose(t[1:] - t[:-1], torch.tensor(1.0 / FPS))


# --- building blocks -------------------------------------------------------------------------


def test_fft_conv_and_sliding_conv_match_direct_conv():
    g = torch.Generator().manual_seed(0)
    w, bias = torch.randn(15, 135, 240, generator=g) * 0.01, torch.randn(15, generator=g)
    seq = torch.randn(135, 40 + 239, generator=g)
    windows = seq.unfold(1, 240, 1).permute(1, 0, 2)
    direct = same_conv1d(windows, w, bias, "direct")
    assert direct.shape == (40, 15, 240)
    torch.testing.assert_close(same_conv1d(windows, w, bias, "fft"), direct, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(sliding_first_conv(seq, w, bias, 40), direct, atol=1e-5, rtol=1e-5)


def test_velocity_repeats_first_difference():
    x = torch.tensor([[0.0], [1.0], [3.0]])
    assert velocity(x)[:, 0].tolist() == [1.0, 1.0, 2.0]
    assert velocity(x[:1]).tolist() == [[0.0]]


def test_normalizer_clips_std():
    take = np.zeros((10, 135), np.float32)
    take[:, 0] = np.arange(10)
    mean, std = fit_normalizer([take, take])
    assert mean.shape == std.shape == (135,) and mean.dtype == np.float32
    assert std[0] == pytest.approx(np.arange(10).std()) and np.all(std[1:] == np.float32(0.01))


def test_forward_shapes():
    model = PeriodicAutoencoder(PAEConfig.small())
    recon, params = model(torch.randn(3, 135, 240))
    assert recon.shape == (3, 135, 240)
    assert set(params) == set(FIELDS)
    assert all(p.shape == (3, 8) for p in params.values())
    with pytest.raises(ValueError):
        model(torch.randn(3, 135, 200))


# --- the released layers: BatchNorm + tanh latent, BatchNorm before atan2 --------------------


def _randomise_norms(model: PeriodicAutoencoder, seed: int) -> None:
    """Running statistics and affine parameters far from their init, so eval mode visibly applies them."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for bn in (model.enc_norm, model.latent_norm, model.phase_norm):
            n = bn.num_features
            bn.running_mean.copy_(torch.randn(n, generator=g))
            bn.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            bn.weight.copy_(torch.rand(n, generator=g) + 0.5)
            bn.bias.copy_(torch.randn(n, generator=g))


def _bn_eval(x: torch.Tensor, bn: torch.nn.BatchNorm1d) -> torch.Tensor:
    """BatchNorm with running statistics on dim 1, written out."""
    shape = (1, -1) + (1,) * (x.ndim - 2)
    scale = (bn.weight / torch.sqrt(bn.running_var + bn.eps)).reshape(shape)
    return (x - bn.running_mean.reshape(shape)) * scale + bn.bias.reshape(shape)


def test_released_layers_in_eval_mode_match_hand_computation():
    torch.manual_seed(0)
    model = PeriodicAutoencoder(PAEConfig.small()).eval()
    assert isinstance(model.latent_norm, torch.nn.BatchNorm1d) and model.latent_norm.num_features == 8
    assert isinstance(model.phase_norm, torch.nn.BatchNorm1d) and model.phase_norm.num_features == 16
    _randomise_norms(model, 1)
    v = torch.randn(2, 135, 240) * 3.0
    with torch.no_grad():
        latent, params = model.encode(v, "direct")
        # codebook/PAE.py order: conv1, BN, tanh, conv2, BN, tanh; per channel Linear(T -> 2), BN(2), atan2
        y = torch.tanh(_bn_eval(F.conv1d(v, model.enc1.weight, model.enc1.bias, padding="same"), model.enc_norm))
        z = torch.tanh(_bn_eval(F.conv1d(y, model.enc2.weight, model.enc2.bias, padding="same"), model.latent_norm))
        phase = []
        for c in range(8):
            xy = z[:, c] @ model.phase_weight[c].T + model.phase_bias[c]  # (B, 2) = channel c's Linear
            rm, rv = model.phase_norm.running_mean[2 * c : 2 * c + 2], model.phase_norm.running_var[2 * c : 2 * c + 2]
            w, b = model.phase_norm.weight[2 * c : 2 * c + 2], model.phase_norm.bias[2 * c : 2 * c + 2]
            xy = (xy - rm) / torch.sqrt(rv + model.phase_norm.eps) * w + b
            phase.append(torch.atan2(xy[:, 1], xy[:, 0]) / (2 * math.pi))
    torch.testing.assert_close(latent, z, atol=1e-5, rtol=1e-5)
    assert latent.abs().max() < 1.0  # tanh bounds the latent
    assert np.abs(wrapped((params["phase"] - torch.stack(phase, 1)).numpy())).max() < 1e-5
    # the running statistics are what eval mode uses: other statistics, other phases
    with torch.no_grad():
        model.phase_norm.running_mean.add_(2.0)
        assert not torch.allclose(model.encode(v, "direct")[1]["phase"], params["phase"], atol=1e-3)


def test_training_mode_normalises_the_phase_inputs_with_batch_statistics():
    torch.manual_seed(0)
    model = PeriodicAutoencoder(PAEConfig.small()).train()
    _randomise_norms(model, 2)
    seen = []
    model.phase_norm.register_forward_hook(lambda mod, args, out: seen.append(out.detach()))
    model(torch.randn(16, 135, 240))
    out = seen[0]  # (B, 16): the values atan2 sees
    # with batch statistics each feature's batch mean is the BN bias and its (biased) std the |weight|
    torch.testing.assert_close(out.mean(0), model.phase_norm.bias.detach(), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(out.std(0, unbiased=False), model.phase_norm.weight.detach().abs(), atol=1e-3,
                               rtol=1e-3)


def test_earlier_variant_has_no_latent_norms_and_an_unbounded_latent():
    torch.manual_seed(0)
    model = PeriodicAutoencoder(dataclasses.replace(PAEConfig.small(), latent_batchnorm=False)).eval()
    assert model.latent_norm is None and model.phase_norm is None
    assert not any("latent_norm" in k or "phase_norm" in k for k in model.state_dict())
    v = torch.randn(2, 135, 240)
    with torch.no_grad():
        model.enc2.weight.mul_(20.0)  # large weights: a tanh after conv2 would squash them below 1
        latent, _ = model.encode(v, "direct")
        y = torch.tanh(model.enc_norm(F.conv1d(v, model.enc1.weight, model.enc1.bias, padding="same")))
        raw = F.conv1d(y, model.enc2.weight, model.enc2.bias, padding="same")
    torch.testing.assert_close(latent, raw, atol=1e-5, rtol=1e-5)  # the second conv's output, as it was
    assert latent.abs().max() > 1.0  # no tanh bounds it


def test_checkpoint_without_the_field_loads_as_the_earlier_variant():
    torch.manual_seed(0)
    old_cfg = dataclasses.replace(PAEConfig.small(), latent_batchnorm=False)
    mean, std = np.zeros(135, np.float32), np.ones(135, np.float32)
    old = TrainedPAE(PeriodicAutoencoder(old_cfg).eval(), mean, std, old_cfg)
    state = state_for_checkpoint(old)
    del state["config"]["latent_batchnorm"]  # what checkpoints written before the field hold
    back = trained_from_checkpoint(state)  # strict load_state_dict: the layers must match
    assert back.config == old_cfg and back.model.latent_norm is None
    take = make_take(60, 3)
    np.testing.assert_array_equal(encode_phase(back, take).phase, encode_phase(old, take).phase)
    assert PAEConfig.from_dict(PAEConfig.small().to_dict()).latent_batchnorm  # a new config keeps its layers


# --- training --------------------------------------------------------------------------------


def test_loss_falls(trained):
    h = np.asarray(trained.history)
    assert len(h) == FAST.steps and np.isfinite(h).all()
    assert h[-10:].mean() < 0.8 * h[:5].mean()
    assert np.isfinite(trained.metrics["final_mse"])
    assert not trained.model.training
    # the released BatchNorms trained along: their running statistics saw every step's batch
    for bn in (trained.model.latent_norm, trained.model.phase_norm):
        assert int(bn.num_batches_tracked) == FAST.steps and not torch.allclose(bn.running_var, torch.ones(1))


@pytest.mark.slow
def test_training_is_deterministic(takes):
    cfg = dataclasses.replace(FAST, steps=3)
    rng_before = torch.get_rng_state()
    a, b = train_pae(takes, cfg), train_pae(takes, cfg)
    assert torch.equal(torch.get_rng_state(), rng_before)  # seeded locally, global RNG untouched
    c = train_pae(takes, dataclasses.replace(cfg, seed=1))
    assert a.history == b.history
    for (k, va), vb in zip(a.model.state_dict().items(), b.model.state_dict().values()):
        assert torch.equal(va, vb), k
    assert a.history != c.history


def test_training_needs_a_full_window():
    with pytest.raises(ValueError):
        train_pae([make_take(100, 0)], FAST)


# --- encoding --------------------------------------------------------------------------------


def test_encode_shapes_and_edges(trained):
    take = make_take(500, 7)
    feats = encode_phase(trained, take)
    for name in FIELDS:
        arr = getattr(feats, name)
        assert arr.shape == (500, 8) and arr.dtype == np.float32, name
        assert np.isfinite(arr).all(), name
    assert np.all(np.abs(feats.phase) <= 0.5)
    # Takes shorter than a window, even a single frame, still get one row per frame.
    for n in (1, 37):
        short = encode_phase(trained, take[:n])
        assert short.phase.shape == (n, 8) and all(np.isfinite(getattr(short, f)).all() for f in FIELDS)


@pytest.mark.parametrize("method", ["sliding", "fft", "direct"])
@pytest.mark.slow
def test_batched_matches_naive(trained, method):
    take = make_take(100, 11)
    naive = encode_phase_naive(trained, take)
    # An odd chunk size so the last chunk is partial.
    assert_features_close(encode_phase(trained, take, batch_windows=37, method=method), naive)


def test_batched_does_not_depend_on_chunking(trained):
    take = make_take(300, 12)
    assert_features_close(encode_phase(trained, take, batch_windows=300), encode_phase(trained, take, batch_windows=64))


def test_phase_is_continuous_on_periodic_input(trained):
    feats = encode_phase(trained, make_take(900, 21, noise=0.02))
    amp = feats.amplitude.mean(0)
    strong = amp >= 0.5 * amp.max()  # channels carrying the motion, not near-silent ones
    step = np.abs(wrapped(np.diff(feats.phase[:, strong], axis=0)))
    # Baseline: the same phases in random frame order, i.e. no temporal coherence (median ~0.25).
    rng = np.random.default_rng(0)
    shuffled = np.abs(wrapped(np.diff(rng.permutation(feats.phase[:, strong]), axis=0)))
    assert np.median(step) < 0.1
    assert np.median(step) < 0.3 * np.median(shuffled)
    # The phase should also advance at the channel's own frequency: f / fps cycles per frame
    # (sign free, the atan2 orientation is learned). Loose bound: this is a 60-step model.
    advance = np.abs(np.median(wrapped(np.diff(feats.phase[:, strong], axis=0)), axis=0))
    ratio = advance / (feats.frequency[:, strong].mean(0) / FPS)
    assert 0.5 < np.median(ratio) < 1.5


# --- checkpoint and profiles -----------------------------------------------------------------


def test_checkpoint_round_trip(trained, tmp_path):
    path = tmp_path / "pae.pt"
    torch.save(state_for_checkpoint(trained), path)
    back = trained_from_checkpoint(torch.load(path, weights_only=True))
    assert back.config == trained.config and back.history == trained.history
    assert back.metrics == trained.metrics
    np.testing.assert_array_equal(back.mean, trained.mean)
    np.testing.assert_array_equal(back.std, trained.std)
    take = make_take(120, 5)
    a, b = encode_phase(trained, take), encode_phase(back, take)
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def test_profiles():
    paper, small = PAEConfig.paper(), PAEConfig.small()
    assert (paper.window, paper.n_channels, paper.hidden, paper.fps) == (240, 8, 15, 60)
    assert (paper.lr, paper.weight_decay, paper.batch_size) == (1e-4, 1e-4, 256)  # codebook.yml's batch
    assert small.batch_size == 32 and paper.latent_batchnorm and small.latent_batchnorm
    # Same architecture; only the optimisation schedule differs.
    for name in ("window", "n_channels", "hidden", "fps", "feature_dim"):
        assert getattr(small, name) == getattr(paper, name)
    assert small.steps < paper.steps
    for cfg in (paper, small):
        assert PAEConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        PAEConfig.from_dict({**small.to_dict(), "bogus": 1})
    with pytest.raises(ValueError):
        PAEConfig(window=2)
    with pytest.raises(ValueError, match="batch_size >= 2"):  # BatchNorm before atan2 needs a batch
        PAEConfig(batch_size=1)
    assert PAEConfig(batch_size=1, latent_batchnorm=False).batch_size == 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        small.lr = 1.0  # type: ignore[misc]
