"""Training vq-wav2vec: the context-prediction loss by hand, the schedules, and a tiny run end to end."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.demo.take import DemoTake, synthesize_take
from pipeline.encoders.registry import pack_checkpoint
from pipeline.encoders.unit_report import phone_scores, step_times
from pipeline.encoders.vqwav2vec import VqWav2VecTrainConfig, encode_units_vqwav2vec, load_vqwav2vec
from pipeline.encoders.vqwav2vec.train import gumbel_temperature, learning_rate, train_vqwav2vec
from pipeline.encoders.vqwav2vec.trainer import context_prediction_loss, sample_negatives
from tests.encoders.vqwav2vec_fixtures import official_shapes

TINY = replace(VqWav2VecTrainConfig.small(), steps=120, warmup_steps=10, batch_size=4)  # the small profile, shorter
TONES_HZ = np.geomspace(150, 4000, 24)


def softplus(x: float) -> float:
    return math.log1p(math.exp(x))


def _case(k_steps: int):
    # C = 1, T = 4, offset 1. Head 0 at t = 0, 1, 2 predicts z[t + 1] = 1, -1, 2 with weights 1, 2, 0;
    # the negatives of target steps u = 1, 2, 3 are steps 0, 3, 1: z = 0.5, 2, 1.
    pred = torch.zeros(1, 1, 4, k_steps)
    pred[0, 0, :, 0] = torch.tensor([1.0, 2.0, 0.0, -1.0])
    targets = torch.tensor([[[0.5, 1.0, -1.0, 2.0]]])
    negatives = torch.tensor([[[2, 0, 3, 1]]])
    return pred, targets, negatives


def test_bce_and_infonce_losses_by_hand():
    pred, targets, negatives = _case(1)
    # positives 1, -2, 0; negatives 0.5, 4, 0
    bce = (softplus(-1) + softplus(0.5) + softplus(2) + softplus(4) + softplus(0) + softplus(0)) / 3
    loss, accuracy = context_prediction_loss(pred, targets, negatives, offset=1)
    assert float(loss) == pytest.approx(bce, rel=1e-6)
    assert float(accuracy) == pytest.approx(1 / 3)  # only t = 0 scores its positive above the negative
    nce = (math.log(1 + math.exp(0.5 - 1)) + math.log(1 + math.exp(4 + 2)) + math.log(2)) / 3
    loss, _ = context_prediction_loss(pred, targets, negatives, offset=1, infonce=True)
    assert float(loss) == pytest.approx(nce, rel=1e-6)
    # a second head (all zeros) predicts 2 steps ahead: 2 more positives, each softplus(0) twice
    pred2, _, _ = _case(2)
    loss, _ = context_prediction_loss(pred2, targets, negatives, offset=1)
    assert float(loss) == pytest.approx((3 * bce + 2 * 2 * math.log(2)) / 5, rel=1e-6)


def test_negatives_are_uniform_over_the_other_steps():
    neg = sample_negatives(2, 5, 4000, torch.Generator().manual_seed(0))
    assert neg.shape == (2, 4000, 5)
    own = torch.arange(5)
    assert not (neg == own).any()
    share = torch.stack([(neg[:, :, 2] == v).float().mean() for v in range(5)])
    np.testing.assert_allclose(share.numpy(), [0.25, 0.25, 0, 0.25, 0.25], atol=0.02)


def test_temperature_anneals_linearly_over_70_percent_then_holds():
    cfg = VqWav2VecTrainConfig.paper()
    assert [gumbel_temperature(s, 100, cfg) for s in (0, 35, 70, 99)] == pytest.approx([2.0, 1.25, 0.5, 0.5])
    assert gumbel_temperature(280_000, 400_000, cfg) == pytest.approx(0.5)
    assert learning_rate(0, 400_000, cfg) == pytest.approx(1e-7)
    assert learning_rate(500, 400_000, cfg) == pytest.approx(5e-3)
    assert learning_rate(400_000, 400_000, cfg) == pytest.approx(1e-6)


def test_paper_profile_is_the_published_model():
    cfg = VqWav2VecTrainConfig.paper()
    model = cfg.model_config()
    assert (model.receptive_field, model.stride, model.embed_dim) == (465, 160, 512)
    assert [layer[1] for layer in cfg.aggregator_layers] == list(range(2, 14))
    assert (cfg.prediction_steps, cfg.n_negatives, cfg.batch_size, cfg.crop_samples) == (8, 10, 10, 150_000)
    assert cfg.step_offset == 3  # ceil(465 / 160)
    small = VqWav2VecTrainConfig.small().model_config()
    assert (small.receptive_field, small.stride) == (465, 160)
    assert VqWav2VecTrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="crop_samples 1000 leaves no step"):
        replace(cfg, crop_samples=1000)


def _speech(seconds: float, seed: int) -> np.ndarray:
    return synthesize_take(DemoTake("2_scott_0_9_9", 2, seconds, seed)).audio


@pytest.fixture(scope="module")
def trained():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny convolutions: one thread beats OpenMP spin-waiting on a shared CI box
    try:
        yield train_vqwav2vec([_speech(10.0, 7), _speech(6.0, 8)], TINY, device="cpu")
    finally:
        torch.set_num_threads(threads)


@pytest.mark.slow
def test_a_tiny_run_lowers_the_loss_and_uses_many_units(trained):
    loss = np.asarray(trained.history["loss"])
    assert loss[-10:].mean() < 0.95 * loss[:10].mean()
    m = trained.metrics
    assert m["units_used_g0"] > 20 and m["units_used_g1"] > 20, m
    assert m["perplexity_g0"] > 5 and m["perplexity_g1"] > 5, m
    assert m["temperature_end"] == pytest.approx(0.5)


def _tones(seconds: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """150 ms tones drawn from 24 pitches: a signal whose near future is predictable from its past."""
    rng = np.random.default_rng(seed)
    which = rng.integers(0, len(TONES_HZ), int(seconds / 0.15))
    t = np.arange(2400) / 16000
    x = np.concatenate([np.sin(2 * np.pi * TONES_HZ[w] * t + rng.uniform(0, 2 * np.pi)) for w in which])
    return (0.3 * x + 0.01 * rng.standard_normal(x.size)).astype(np.float32), which


@pytest.mark.slow
def test_context_prediction_learns_and_its_units_tell_the_tones_apart():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        run = train_vqwav2vec([_tones(10, 1)[0], _tones(6, 2)[0]], replace(TINY, steps=100), device="cpu")
    finally:
        torch.set_num_threads(threads)
    h = {k: np.asarray(v) for k, v in run.history.items()}
    # InfoNCE among 1 + 10 candidates: chance is a loss of ln 11 and an accuracy of 1/11
    assert h["cpc_loss"][-20:].mean() < math.log(11) - 0.1
    assert h["accuracy"][-20:].mean() > 1.5 / 11
    audio, which = _tones(8, 5)
    units = encode_units_vqwav2vec(run.model, audio).reshape(-1, 2)
    times = step_times(len(audio))
    inside = times * 16000 < len(audio)
    tone = np.full(len(times), None, dtype=object)
    tone[inside] = which[(times[inside] * 16000).astype(int) // 2400].astype(str)
    for g in range(2):
        scores = phone_scores(units[:, g], tone)
        assert scores.mutual_information_bits - scores.chance_mi_bits > 0.4, scores


@pytest.mark.slow
def test_trained_weights_have_fairseq_keys_and_round_trip_to_identical_units(trained, tmp_path):
    state = trained.model.to_state()
    expected = {k: v for k, v in official_shapes("gumbel", channels=32, vq_depth=1).items()
                if k.startswith(("feature_extractor", "vector_quantizer"))}
    assert {k: tuple(v.shape) for k, v in state["model"].items()} == expected
    audio = _speech(9.0, 11)
    units = encode_units_vqwav2vec(trained.model, audio)
    assert units.shape == (3, 398, 2)
    torch.save(pack_checkpoint("audio_units_vqwav2vec", state), tmp_path / "w2v.pt")  # as the warehouse stores it
    torch.save(state, tmp_path / "state.pt")
    for path in (tmp_path / "w2v.pt", tmp_path / "state.pt"):
        np.testing.assert_array_equal(encode_units_vqwav2vec(load_vqwav2vec(path), audio), units)


def test_training_is_deterministic_on_cpu():
    clips = [_speech(4.5, 3)]
    cfg = replace(TINY, steps=3)
    a, b = (train_vqwav2vec(clips, cfg, device="cpu") for _ in range(2))
    for key, value in a.model.state_dict().items():
        torch.testing.assert_close(value, b.model.state_dict()[key], rtol=0, atol=0)
    assert a.history["loss"] == b.history["loss"]


def test_too_short_audio_is_refused_with_the_lengths():
    with pytest.raises(ValueError, match="at least 16000 samples.*longest training clip has 8000"):
        train_vqwav2vec([np.zeros(8000, np.float32)], TINY, device="cpu")
