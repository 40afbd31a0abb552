"""QPGesture's released training choices, each a config field: what every one of them changes, on tiny data."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline.encoders.gesture_vqvae import EMACodebook, GestureVQVAE, VQVAEConfig, train_vqvae, window_batches
from pipeline.encoders.phase_pae import PAEConfig, PeriodicAutoencoder, pae_loss, train_pae, window_times
from pipeline.encoders.registry import TrainingSet, TrainRequest, apply_options, profile_config
from pipeline.encoders.released import pose_training_inputs, steps_per_epoch, with_mirrors
from pipeline.encoders.vqwav2vec import VqWav2VecTrainConfig
from pipeline.encoders.vqwav2vec.train import gumbel_temperature
from pipeline.motion.joint_maps import BEAT, UPPER_BODY_JOINTS
from pipeline.motion.mirror import lateral_axis, mirror_poses
from pipeline.motion.rotations import euler_to_matrix

TINY_VQ = VQVAEConfig(n_codes=8, code_dim=8, width=8, window=16, stride=8, lr=1e-2, betas=(0.9, 0.999),
                      batch_size=4, steps=10)
TINY_PAE = PAEConfig(window=16, n_channels=2, hidden=3, lr=1e-3, batch_size=4, steps=4, restart_period=4,
                     restart_mult=1)


def _takes(n_frames=(120, 80), seed=0):
    rng = np.random.default_rng(seed)
    return [rng.normal(size=(n, 135)).astype(np.float32) for n in n_frames]


# ---------------------------------------------------------------- VQ-VAE schedule


@pytest.mark.slow
def test_multistep_lr_drops_tenfold_after_each_milestone():
    trained = train_vqvae(_takes(), apply_options(TINY_VQ, {"lr_milestones": "3,7"}))
    lr = trained.history["lr"]
    # MultiStepLR steps once per update: updates 1-3 at lr, 4-7 at lr * 0.1, 8-10 at lr * 0.01
    assert lr == pytest.approx([1e-2] * 3 + [1e-3] * 4 + [1e-4] * 3, rel=1e-9)
    assert trained.metrics["final_lr"] == pytest.approx(1e-4, rel=1e-9)


@pytest.mark.slow
def test_epochs_count_passes_over_the_windows_and_milestones_count_epochs():
    takes = _takes()  # windows of 16 at stride 8: (120-16)//8+1 = 14 and (80-16)//8+1 = 9, 23 in all
    assert len(window_batches(takes, 16, 8)) == 23 and steps_per_epoch(23, 4) == 5  # drop_last: 23 // 4
    trained = train_vqvae(takes, VQVAEConfig(**{**TINY_VQ.to_dict(), "betas": (0.9, 0.999), "epochs": 3,
                                                "lr_milestones": (1, 2)}))
    assert trained.metrics["train_steps"] == 15
    assert trained.history["lr"] == pytest.approx([1e-2] * 5 + [1e-3] * 5 + [1e-4] * 5, rel=1e-9)


@pytest.mark.slow
def test_default_schedule_is_constant():
    trained = train_vqvae(_takes(), TINY_VQ)
    assert set(trained.history["lr"]) == {1e-2}


# ---------------------------------------------------------------- mirror augmentation


def _pose(angles: dict[str, tuple[float, float, float]], to_matrix) -> np.ndarray:
    """One (1, 135) frame: each joint's matrix from its X, Y, Z channel angles (identity when not given)."""
    mats = [to_matrix(angles.get(j, (0.0, 0.0, 0.0))) for j in UPPER_BODY_JOINTS]
    return np.concatenate([m.reshape(9) for m in mats])[None].astype(np.float32)


def _physical(xyz):  # gesturedb's physical convention on BEAT's Xrotation Yrotation Zrotation channels
    return euler_to_matrix(np.asarray(xyz, dtype=np.float64), "XYZ")


def _qpgesture(xyz):  # the released convention: scipy's intrinsic 'ZXY' fed the same X, Y, Z triple
    return Rotation.from_euler("ZXY", xyz, degrees=True).as_matrix()


ANGLES = {"RightArm": (10.0, 20.0, 30.0), "LeftForeArm": (-40.0, 15.0, 5.0), "Spine1": (7.0, -9.0, 11.0)}
# pymo's Mirror(axis='X'): the twin's angles, X kept, Y and Z negated
MIRRORED = {"LeftArm": (10.0, -20.0, -30.0), "RightForeArm": (-40.0, -15.0, -5.0), "Spine1": (7.0, 9.0, -11.0)}


@pytest.mark.parametrize("to_matrix, axis", [(_physical, "x"), (_qpgesture, "z")])
def test_mirror_swaps_left_and_right_and_reflects_the_lateral_axis(to_matrix, axis):
    mirrored = mirror_poses(_pose(ANGLES, to_matrix), BEAT.joints, axis)
    np.testing.assert_allclose(mirrored, _pose(MIRRORED, to_matrix), atol=1e-6)


def test_mirror_by_hand_on_one_matrix():
    pose = np.zeros((1, 135), np.float32)
    right_arm = UPPER_BODY_JOINTS.index("RightArm")
    pose[0, 9 * right_arm: 9 * right_arm + 9] = np.arange(1, 10)  # rows (1 2 3), (4 5 6), (7 8 9)
    out = mirror_poses(pose, BEAT.joints, "x").reshape(15, 9)
    left_arm = UPPER_BODY_JOINTS.index("LeftArm")
    # the x row and column change sign, their crossing (entry 0, 0) twice, i.e. not at all
    assert out[left_arm].tolist() == [1, -2, -3, -4, 5, 6, -7, 8, 9]
    assert not out[right_arm].any()
    np.testing.assert_array_equal(mirror_poses(out.reshape(1, 135), BEAT.joints, "x"), pose)  # an involution


def test_mirror_doubles_the_training_windows():
    takes = _takes()
    doubled = with_mirrors(takes, "x", None)
    assert len(doubled) == 4 and np.array_equal(doubled[2], mirror_poses(takes[0], BEAT.joints, "x"))
    assert len(window_batches(doubled, 16, 8)) == 2 * len(window_batches(takes, 16, 8))
    trained = train_vqvae(takes, apply_options(TINY_VQ, {"mirror": "x", "steps": "1"}))
    assert trained.metrics["n_windows"] == 46
    with pytest.raises(ValueError, match="resolved from the training skeleton"):
        with_mirrors(takes, "auto", None)


def _beat_skeleton():
    from pipeline.datasets.beat.skeleton import beat_skeleton

    s = beat_skeleton(2)
    return SimpleNamespace(skeleton_id="beat-2", names=list(s.names), offsets=s.offsets, channels=list(s.channels),
                           joint_map=BEAT)


def test_auto_mirror_axis_comes_from_the_skeleton_and_convention():
    skeleton = _beat_skeleton()
    assert lateral_axis(skeleton, "physical") == "x"  # the arms lie at -x (right) and +x (left)
    assert lateral_axis(skeleton, "qpgesture") == "z"  # the X channel's angle turns about Z in 'ZXY'
    data = TrainingSet(_takes(), "fp", [2], "train", 2, skeleton, rotation_convention="qpgesture")
    config, extras = pose_training_inputs(data, apply_options(TINY_VQ, {"mirror": "auto"}))
    assert config.mirror == "z" and extras == {"joints": BEAT.joints}
    flat = SimpleNamespace(**{**vars(skeleton), "offsets": np.zeros_like(skeleton.offsets)})
    with pytest.raises(ValueError, match="set the mirror axis"):
        lateral_axis(flat)


# ---------------------------------------------------------------- VQ-VAE codebook and init


def _dead_code_update(restart_reset: bool) -> EMACodebook:
    torch.manual_seed(0)
    book = EMACodebook(2, 2, decay=0.5, dead_threshold=1.0, laplace_eps=0.0, restart_reset=restart_reset)
    z = torch.tensor([[1.0, 0.0], [1.0, 0.2], [0.9, 0.1]])
    book.init_from(z[:2])
    book.embedding.copy_(torch.tensor([[1.0, 0.0], [50.0, 50.0]]))  # code 1 far away: it wins nothing
    book.ema_sum.copy_(book.embedding * book.ema_count[:, None])
    assert book.update(z, book.nearest(z)) == 1
    return book


def test_a_restarted_code_keeps_its_ema_statistics_as_released():
    kept = _dead_code_update(restart_reset=False)
    # count 1 -> 0.5 * 1 + 0.5 * 0 = 0.5 < 1: dead, moved to a batch vector, but count and sum stay decayed
    assert kept.ema_count.tolist() == pytest.approx([2.0, 0.5])
    assert kept.ema_sum[1].tolist() == pytest.approx([25.0, 25.0])
    assert kept.embedding[1].tolist() in [r.tolist() for r in torch.tensor([[1.0, 0.0], [1.0, 0.2], [0.9, 0.1]])]
    reset = _dead_code_update(restart_reset=True)
    assert reset.ema_count.tolist() == pytest.approx([2.0, 1.0])  # ours: the count restarts at the threshold
    assert reset.ema_sum[1].tolist() == pytest.approx(reset.embedding[1].tolist())


def test_no_laplace_smoothing_means_sum_over_count():
    book = _dead_code_update(restart_reset=False)
    # code 0: count 0.5 * 1 + 0.5 * 3, sum 0.5 * (1, 0) + 0.5 * (2.9, 0.3), centre = sum / count exactly
    assert book.embedding[0].tolist() == pytest.approx([(0.5 + 1.45) / 2.0, 0.15 / 2.0])


def test_output_conv_init():
    zero = GestureVQVAE(TINY_VQ).decoder[-1]
    default = GestureVQVAE(apply_options(TINY_VQ, {"zero_output_init": "false"})).decoder[-1]
    assert not zero.weight.any() and not zero.bias.any()
    assert default.weight.abs().sum() > 0 and default.bias.abs().sum() > 0


# ---------------------------------------------------------------- PAE


def test_released_time_axis_is_linspace_minus_2_to_2():
    released = window_times(240, 60, "released")
    assert torch.equal(released, torch.from_numpy(np.linspace(-2, 2, 240, dtype=np.float32)))
    assert released[1] - released[0] == pytest.approx(4 / 239) and released[-1] == 2.0
    assert torch.allclose(window_times(240, 60), (torch.arange(240) - 119.5) / 60)
    model = PeriodicAutoencoder(PAEConfig(time_axis="released"))
    assert torch.equal(model.t, torch.from_numpy(np.linspace(-2, 2, 240, dtype=np.float32)))


def test_pae_loss_is_scaled_mse():
    recon, target = torch.zeros(1, 2, 3), torch.tensor([[[1.0, 2.0, 3.0], [0.0, 0.0, 2.0]]])
    assert pae_loss(recon, target).item() == pytest.approx(18 / 6)  # (1 + 4 + 9 + 4) / 6
    assert pae_loss(recon, target, 300.0).item() == pytest.approx(300 * 18 / 6)
    plain = train_pae(_takes(), TINY_PAE)
    scaled = train_pae(_takes(), apply_options(TINY_PAE, {"loss_scale": "300"}))
    assert scaled.history[0] == pytest.approx(300 * plain.history[0], rel=1e-5)  # same weights, same batch


def test_pae_epochs_and_restarts_in_epochs():
    takes = _takes((40, 30))  # stride-1 windows of 16: 25 + 15 = 40, 10 updates of 4 per epoch
    config = apply_options(TINY_PAE, {"epochs": "3", "restart_period": "1", "restart_mult": "2"})
    trained = train_pae(takes, config)
    assert trained.metrics["train_steps"] == 30 and len(trained.history) == 30
    mirrored = train_pae(takes, apply_options(config, {"mirror": "x"}))
    assert mirrored.metrics["train_steps"] == 60  # the mirror images double the windows, so the epochs


# ---------------------------------------------------------------- normaliser


def test_all_takes_normaliser_is_the_mean_and_std_of_every_split():
    train, val, test = _takes((60, 50, 40), seed=1)
    frames = np.concatenate([train, val, test]).astype(np.float64)
    mean, std = frames.mean(0), np.maximum(frames.std(0), 0.01)
    data = TrainingSet([train], "fp", [2], "train", 1, None, all_clips=lambda: [train, val, test])
    config, extras = pose_training_inputs(data, apply_options(TINY_VQ, {"normalizer_scope": "all", "steps": "1"}))
    vq = train_vqvae(data.clips, config, **extras)
    np.testing.assert_allclose(vq.mean, mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(vq.std, std, rtol=1e-5)
    pae = train_pae(data.clips, apply_options(TINY_PAE, {"normalizer_scope": "all", "steps": "1"}), **extras)
    np.testing.assert_allclose(pae.mean, mean, rtol=1e-5, atol=1e-6)
    split_only = train_vqvae(data.clips, apply_options(TINY_VQ, {"steps": "1"}))
    np.testing.assert_allclose(split_only.mean, train.mean(0), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="only its split"):
        pose_training_inputs(TrainingSet([train], "fp", [2], "train", 1), apply_options(TINY_VQ,
                                                                                         {"normalizer_scope": "all"}))


# ---------------------------------------------------------------- presets


def test_released_options_per_profile():
    vq, pae = VQVAEConfig.released_options("paper"), PAEConfig.released_options("paper")
    assert vq["epochs"] == 500 and vq["lr_milestones"] == (100, 200) and vq["lr_gamma"] == 0.1
    assert pae["epochs"] == 70 and pae["restart_period"] == 10 and pae["restart_mult"] == 2
    assert pae["time_axis"] == "released" and pae["loss_scale"] == 300.0
    assert set(vq) == set(VQVAEConfig.RELEASED_FIELDS) and set(pae) == set(PAEConfig.RELEASED_FIELDS)
    # small: the schedules scaled to the steps (milestones at 1/5 and 2/5, restart cycles 1/7, 2/7, 4/7)
    assert VQVAEConfig.released_options("small", 100)["lr_milestones"] == (20, 40)
    assert PAEConfig.released_options("small", 70)["restart_period"] == 10
    request = TrainRequest(profile="paper", options=VQVAEConfig.released_options("paper"))
    assert profile_config(VQVAEConfig, request).mirror == "auto"
    # a config stored before the fields existed restores with the behaviour it was trained with
    ours = {VQVAEConfig: {"epochs": 0, "lr_milestones": (), "mirror": "off", "restart_reset": True,
                          "zero_output_init": True, "normalizer_scope": "split"},
            PAEConfig: {"time_axis": "centred", "loss_scale": 1.0, "epochs": 0, "mirror": "off",
                        "normalizer_scope": "split"}}
    for config_type, fields in ours.items():
        stored = {k: v for k, v in config_type.small().to_dict().items() if k not in fields}
        restored = config_type.from_dict(stored)
        assert {f: getattr(restored, f) for f in fields} == fields


def test_vqwav2vec_released_is_fairseqs_command():
    options = VqWav2VecTrainConfig.released_options("paper")
    assert options == {"prediction_steps": 12, "warmup_steps": 1000, "warmup_init_lr": 1e-7, "lr": 1e-5,
                       "min_lr": 1e-6, "temp_decay": 0.999995}
    assert VqWav2VecTrainConfig.released_options("small") == {}
    config = apply_options(VqWav2VecTrainConfig.paper(), options)
    assert gumbel_temperature(0, 400_000, config) == 2.0
    assert gumbel_temperature(1000, 400_000, config) == pytest.approx(2.0 * 0.999995 ** 1000)
    assert gumbel_temperature(300_000, 400_000, config) == 0.5  # 2 * 0.999995^300k < 0.5: held at temp_end
