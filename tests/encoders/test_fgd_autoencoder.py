"""The FGD autoencoder: GENEA's EmbeddingNet sizes, its loss, training, checkpoints, and its registry entry."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline.datasets.beat.skeleton import beat_skeleton
from pipeline.encoders.fgd_autoencoder import (
    EmbeddingNet,
    FGDConfig,
    reconstruction_loss,
    reference_positions,
    state_for_checkpoint,
    train_fgd,
    trained_from_checkpoint,
)
from pipeline.encoders.registry import encoder_kind
from pipeline.motion.kinematics import forward_kinematics
from pipeline.motion.upper_body import UPPER_BODY_JOINTS, upper_body_columns, upper_body_rotmat


@pytest.mark.parametrize("window, flat, decoded", [(30, 320, 120), (60, 800, 240), (90, 1280, 360)])
def test_layer_sizes_are_genea_embedding_net(window, flat, decoded):
    # embedding_net.py lists in_channels 320 / 800 / 1280 and out_channels 120 / 240 / 360 for 30 / 60 / 90 frames
    net = EmbeddingNet(42, window)
    assert net.encoder_out[0].in_features == flat and net.decoder_pre[-1].out_features == decoded
    feat, recon = net(torch.zeros(2, window, 42))
    assert feat.shape == (2, 32) and recon.shape == (2, window, 42)
    # nn.LeakyReLU(True) in GENEA sets the negative slope to 1.0: the dense layers' activations pass everything
    assert net.encoder_out[2].negative_slope == 1.0 and net.encoder_conv[0][2].negative_slope == 0.2


def test_loss_is_l1_plus_l1_of_frame_differences_summed_over_the_batch():
    target = torch.zeros(3, 5, 2)
    assert float(reconstruction_loss(target + 1.0, target)) == pytest.approx(3.0)  # |1| per value, no diff error
    ramp = torch.arange(5.0)[None, :, None].expand(3, 5, 2)
    # |ramp| averages 2, its differences are all 1: (2 + 1) per window
    assert float(reconstruction_loss(ramp, target)) == pytest.approx(9.0)


def _rotations(rng: np.random.Generator, frames: int) -> np.ndarray:
    t = np.arange(frames)[:, None, None] / 60
    angles = 0.4 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, (1, 15, 3)) * t + rng.uniform(0, 6, (1, 15, 3)))
    return Rotation.from_rotvec(angles.reshape(-1, 3)).as_matrix().reshape(frames, 135).astype(np.float32)


def test_reference_positions_are_fk_on_speaker_2():
    sk = beat_skeleton(2)
    rng = np.random.default_rng(0)
    motion = np.zeros((4, sk.n_channels))  # hips at rest: the chain's root rotation is the identity
    for jc in upper_body_columns(list(sk.names), list(sk.channels)):
        motion[:, list(jc.rotation_columns)] = rng.uniform(-50, 50, (4, 3))
    world = forward_kinematics(sk.parents, sk.offsets, sk.channels, motion)
    upper = world[:, [sk.names.index(j) for j in UPPER_BODY_JOINTS]]
    expected = (upper[:, 1:] - upper[:, :1]).reshape(4, 42)
    got = reference_positions(upper_body_rotmat(list(sk.names), list(sk.channels), motion), 2)
    np.testing.assert_allclose(got, expected, atol=1e-3)


@pytest.fixture
def one_thread():
    """Tiny batches: torch's intra-op threads only add synchronisation (and spin when the cores are busy)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_training_is_deterministic_and_survives_a_checkpoint(one_thread):
    rng = np.random.default_rng(1)
    clips = [_rotations(rng, 300), _rotations(rng, 240)]
    config = replace(FGDConfig.small(), window=30, steps=25, batch_size=16)
    first, again = train_fgd(clips, config), train_fgd(clips, config)
    assert first.history == again.history and np.mean(first.history[-5:]) < np.mean(first.history[:5])
    # windows every 15 frames: (300 - 30) / 15 + 1 = 19 and (240 - 30) / 15 + 1 = 15
    assert first.metrics["windows"] == 34
    feats, raw = first.embed(clips)
    assert feats.shape == (34, 32) and raw.shape == (34, 30 * 42)
    # the raw space is the normalised input: window 0 of clip 0 is its first 30 frames
    first_window = (reference_positions(clips[0], 2)[:30] - first.mean) / first.std
    np.testing.assert_allclose(raw[0], first_window.ravel(), rtol=1e-5, atol=1e-5)
    groups = first.embed_groups([[clips[1]], clips])  # one pass, split back: 15 windows, then 34
    assert [len(f) for f, _ in groups] == [15, 34]
    np.testing.assert_allclose(groups[1][0], feats, rtol=1e-5, atol=1e-6)  # batch norm in eval mode: per window
    restored = trained_from_checkpoint(state_for_checkpoint(first))
    assert restored.config == config
    np.testing.assert_array_equal(restored.embed(clips)[0], feats)
    with pytest.raises(ValueError, match="at least 2 windows"):
        train_fgd([clips[0][:20]], config)
    with pytest.raises(ValueError, match="at least 12 frames"):
        FGDConfig(window=8)


def test_registered_as_the_fgd_group():
    kind = encoder_kind("fgd_autoencoder")
    assert (kind.group, kind.id_prefix, kind.trains_on, kind.tables) == ("fgd", "fgd", "poses", ())
    assert FGDConfig.paper().epochs == 50 and FGDConfig.paper().lr == 5e-4 and FGDConfig.paper().batch_size == 64
