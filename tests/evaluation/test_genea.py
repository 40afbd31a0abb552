"""GENEA's jerk, acceleration, speed histograms, Hellinger distance and CCA against hand-computed values."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from pipeline.evaluation.common import MeanStd
from pipeline.evaluation.genea import (
    GeneaProtocol,
    acceleration,
    bin_edges,
    cca_score,
    global_cca,
    hellinger,
    jerk,
    joint_speed_counts,
    per_sequence_cca,
    selected_histogram,
)
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.reprgesture import ReprProtocol
from pipeline.motion.positions import POSITION_JOINTS

FPS = 60
RIGHT, LEFT = POSITION_JOINTS.index("RightHand"), POSITION_JOINTS.index("LeftHand")


def _along_x(x: np.ndarray, joints: int = 1) -> np.ndarray:
    p = np.zeros((x.size, joints, 3))
    p[:, :, 0] = x[:, None]
    return p


def test_cubic_jerk_and_acceleration_and_their_scale():
    # x = t^3, h = 1/60: the third difference is exactly 6 h^3, the second at step n is 6 h^3 (n + 1).
    frames = 61
    p = _along_x((np.arange(frames) / FPS) ** 3)
    assert jerk(p, FPS) == pytest.approx(6.0, rel=1e-6)  # 6 h^3 x 60^3
    assert acceleration(p, FPS) == pytest.approx(3.0 * (frames - 1) / FPS, rel=1e-9)  # mean of 6 h (n + 1)
    # The Repr scripts multiply by 20 whatever the data's rate: 6 h^3 x 20^3 = 6 / 27.
    assert jerk(p, 20) == pytest.approx(6.0 / 27.0, rel=1e-6)
    assert acceleration(p, 20) == pytest.approx(3.0 * (frames - 1) / FPS ** 3 * 400, rel=1e-9)


def test_protocol_jerk_is_mean_and_population_std_over_sequences():
    t = np.arange(120) / FPS
    seqs = [_along_x(a * t ** 3, joints=14) for a in (1.0, 2.0)]  # jerks 6 and 12
    ref = Reference(Sequences(seqs))
    got = GeneaProtocol().kinematics(Sequences(seqs), ref)
    assert got["jerk"] == MeanStd(pytest.approx(9.0, rel=1e-6), pytest.approx(3.0, rel=1e-6))
    repr_jerk = ReprProtocol().kinematics(Sequences(seqs), ref)["jerk"]
    assert repr_jerk.mean == pytest.approx(9.0 / 27.0, rel=1e-6)


def test_bins_are_genea_arange():
    assert bin_edges(1.0, 49.0).tolist() == list(range(50))
    assert len(bin_edges(0.05, 49.0)) == 981 and bin_edges(0.05, 49.0)[-1] == pytest.approx(49.0)


def test_two_frame_histograms_all_joints_and_wrists_and_hellinger():
    # Two frames: one speed per joint. Generated: right wrist 0.75 cm/s (bin 0), left wrist 2.4 cm/s (bin 2),
    # the other 12 joints 0.5 cm/s (bin 0). Truth: every joint 0.5 cm/s.
    gen = np.zeros((2, 14, 3))
    gen[1, :, 0] = 0.5 / FPS
    gen[1, RIGHT, 0], gen[1, LEFT, 0] = 0.75 / FPS, 2.4 / FPS
    truth = np.zeros((2, 14, 3))
    truth[1, :, 0] = 0.5 / FPS
    edges = bin_edges(1.0, 49.0)
    counts = joint_speed_counts([gen], FPS, edges)
    assert counts.shape == (14, 49) and counts[:, 0].sum() == 13 and counts[LEFT, 2] == 1
    wrists = selected_histogram(counts, [RIGHT, LEFT])
    assert wrists[:3].tolist() == [1.0, 0.0, 1.0]
    truth_wrists = selected_histogram(joint_speed_counts([truth], FPS, edges), [RIGHT, LEFT])
    # p = (1/2, 0, 1/2), q = (1, 0, 0): sqrt(1 - sqrt(1/2))
    assert hellinger(wrists, truth_wrists) == pytest.approx(math.sqrt(1 - math.sqrt(0.5)))
    # GENEA's protocol compares the all-joint "Total" column: generated (13, 0, 1) of 14, truth (14, 0, 0):
    # p = (13/14, 0, 1/14), q = (1, 0, 0), so H = sqrt(1 - sqrt(13/14)) = 0.19...
    protocol = GeneaProtocol()
    total = protocol.histogram([gen])
    assert total[:3].tolist() == [13.0, 0.0, 1.0] and total.sum() == 14
    assert hellinger(total, protocol.histogram([truth])) == pytest.approx(math.sqrt(1 - math.sqrt(13 / 14)))
    assert hellinger(total, protocol.histogram([truth])) == pytest.approx(0.19072, abs=1e-5)
    # the wrists-only variant (the Repr protocol's joints) on the same data: sqrt(1 - sqrt(1/2)) = 0.54...
    wrist_protocol = replace(protocol, hist_joints=ReprProtocol().hist_joints)
    assert hellinger(wrist_protocol.histogram([gen]), wrist_protocol.histogram([truth])) == pytest.approx(
        0.5411961, abs=1e-7)
    # The released per-bin form: bin 0 holds 1 wrist of 13 joints, bin 2 one of one: (1/13, 0, 1) -> (1/14, 0, 13/14);
    # the truth's bin 0 holds 2 wrists of 14 joints -> (1, 0, 0).
    per_bin = replace(wrist_protocol, hist_normalisation="per_bin_total")
    assert hellinger(per_bin.histogram([gen]), per_bin.histogram([truth])) == pytest.approx(math.sqrt(1 - math.sqrt(1 / 14)))


def test_the_protocols_hellinger_on_positions_that_move_only_the_wrists():
    # Only the wrists move in the generated motion (2.4 cm/s); the truth moves every joint at 0.5 cm/s. All joints:
    # generated (12, 0, 2) of 14 against (14, 0, 0): sqrt(1 - sqrt(12/14)); wrists: (0, 0, 2) against (2, 0, 0):
    # disjoint, distance 1.
    steps = np.arange(4)[:, None]  # 4 frames, 3 equal steps: every count x 3, the distributions unchanged
    gen, truth = np.zeros((4, 14, 3)), np.zeros((4, 14, 3))
    gen[:, [RIGHT, LEFT], 0] = steps * 2.4 / FPS
    truth[:, :, 0] = steps * 0.5 / FPS
    ref = Reference(Sequences([truth]))
    assert GeneaProtocol().kinematics(Sequences([gen]), ref)["hellinger"] == pytest.approx(
        math.sqrt(1 - math.sqrt(12 / 14)))
    assert replace(GeneaProtocol(), hist_joints=("RightHand", "LeftHand")).kinematics(
        Sequences([gen]), ref)["hellinger"] == pytest.approx(1.0)


def test_histogram_edges_and_scale():
    edges = np.array([0.0, 1.0, 2.0])
    p = _along_x(np.array([0.0, 1.0, 3.0, 3.5, 6.0]))  # at 1 fps: speeds 1, 2 (the closed last edge), 0.5, 2.5
    assert joint_speed_counts([p], 1, edges)[0].tolist() == [1.0, 2.0]
    assert joint_speed_counts([p], 1, edges)[0].tolist() == np.histogram([1, 2, 0.5, 2.5], edges)[0].tolist()
    fast = _along_x(np.array([0.0, 2.5]) / FPS)
    assert joint_speed_counts([fast], FPS, edges)[0].tolist() == [0.0, 0.0]  # above the last edge: dropped
    assert joint_speed_counts([fast], 20, edges)[0].tolist() == [1.0, 0.0]  # x 20 instead of 60: 0.833 cm/s
    assert math.isnan(hellinger(np.zeros(2), np.ones(2)))
    assert hellinger(np.array([2.0, 0.0]), np.array([3.0, 3.0])) == pytest.approx(math.sqrt(1 - math.sqrt(0.5)))


@pytest.mark.parametrize("solver", ["sklearn", "closed_form"])
def test_cca_of_a_linear_relation_is_one(solver):
    rng = np.random.default_rng(1)
    x = rng.standard_normal((400, 4))
    y = x @ rng.standard_normal((4, 4)) + rng.standard_normal(4)
    assert cca_score(x, y, solver) == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize("solver", ["sklearn", "closed_form"])
def test_cca_in_one_dimension_is_absolute_pearson(solver):
    rng = np.random.default_rng(2)
    x = rng.standard_normal(300)
    y = -0.5 * x + rng.standard_normal(300)
    expected = abs(np.corrcoef(x, y)[0, 1])
    assert cca_score(x[:, None], y[:, None], solver) == pytest.approx(expected, abs=1e-6)
    padded = np.hstack([x[:, None], np.full((300, 1), 7.0)])  # a constant coordinate is dropped
    assert cca_score(padded, y[:, None], solver) == pytest.approx(expected, abs=1e-6)
    assert math.isnan(cca_score(np.ones((300, 2)), y[:, None], solver))


def test_cca_solvers_agree_on_correlated_positions():
    rng = np.random.default_rng(3)
    base = np.cumsum(rng.standard_normal((500, 6)), axis=0)
    gen = base @ rng.standard_normal((6, 9)) + 3.0 * rng.standard_normal((500, 9))
    sk, cf = cca_score(gen, base, "sklearn"), cca_score(gen, base, "closed_form")
    assert 0.5 < cf < 1.0 and sk == pytest.approx(cf, abs=1e-4)


def test_global_and_per_sequence_cca():
    rng = np.random.default_rng(4)
    gt = [rng.standard_normal((200, 1)), rng.standard_normal((150, 1))]
    gen = [gt[0].copy(), np.vstack([gt[1] + 10.0, np.zeros((30, 1))])]  # sequence 2: offset, and longer
    per = per_sequence_cca(gen, gt)
    assert per.mean == pytest.approx(1.0) and per.std == pytest.approx(0.0, abs=1e-9)
    # Concatenated, the offset is a jump the truth lacks: an ordinary 1-D correlation of the cut pairs.
    expected = abs(np.corrcoef(np.vstack([gen[0], gen[1][:150]])[:, 0], np.vstack(gt)[:, 0])[0, 1])
    assert global_cca(gen, gt) == pytest.approx(expected, abs=1e-6)


def _slow_pair() -> tuple[np.ndarray, np.ndarray]:
    """Two 2-D signals whose canonical correlations are 0.9 and 0.8995: NIPALS creeps towards the first."""
    rng = np.random.default_rng(0)
    q, _ = np.linalg.qr(rng.standard_normal((300, 4)))
    q, _ = np.linalg.qr(q - q.mean(0))
    x0, u = q[:, :2], q[:, 2:]
    r1, r2 = 0.9, 0.8995
    y0 = np.stack([r1 * x0[:, 0] + np.sqrt(1 - r1 ** 2) * u[:, 0], r2 * x0[:, 1] + np.sqrt(1 - r2 ** 2) * u[:, 1]], 1)
    rot = np.array([[np.cos(1.0), -np.sin(1.0)], [np.sin(1.0), np.cos(1.0)]])
    return x0 @ rot * [3.0, 1.0], y0 @ rot.T * [1.0, 2.0]


def _sklearn_cca(x: np.ndarray, y: np.ndarray, max_iter: int, tol: float) -> float:
    import warnings

    from sklearn.cross_decomposition import CCA
    from sklearn.exceptions import ConvergenceWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)  # tol 0: it runs to max_iter on purpose
        a, b = CCA(n_components=1, max_iter=max_iter, tol=tol).fit(x, y).transform(x, y)
    return float(np.corrcoef(a[:, 0], b[:, 0])[0, 1])


def test_genea_cca_iterates_1500_times_the_repr_variant_500():
    # GENEA's cca.py builds CCA(n_components=1, max_iter=1500); UnifiedGesture's CCA(n_components=1), sklearn's
    # default 500. At sklearn's tol the iteration stops long before either; tol 0 makes it run to max_iter, so
    # the count shows: 500 and 1500 iterations give different correlations, both below the exact 0.9.
    x, y = _slow_pair()
    assert cca_score(x, y, "closed_form") == pytest.approx(0.9, abs=1e-9)
    at_1500, at_500 = _sklearn_cca(x, y, 1500, 0.0), _sklearn_cca(x, y, 500, 0.0)
    assert at_500 < at_1500 < 0.9 and at_1500 - at_500 > 1e-4
    assert cca_score(x, y, max_iter=1500, tol=0.0) == pytest.approx(at_1500, abs=1e-12)
    gen, truth = np.zeros((300, 14, 3)), np.zeros((300, 14, 3))  # the pair as one joint's x and y of positions
    gen[:, 0, :2], truth[:, 0, :2] = x, y
    ref = Reference(Sequences([truth]))
    genea = replace(GeneaProtocol(), cca_tol=0.0).kinematics(Sequences([gen]), ref)
    repr_ = replace(ReprProtocol(), cca_tol=0.0).kinematics(Sequences([gen]), ref)
    assert genea["global_cca"] == pytest.approx(at_1500, abs=1e-12)
    assert repr_["global_cca"] == pytest.approx(at_500, abs=1e-12)
    assert genea["cca"].mean == pytest.approx(at_1500, abs=1e-12)
    # at the default tolerance both stop early, as GENEA's runs do
    assert GeneaProtocol().kinematics(Sequences([gen]), ref)["global_cca"] == pytest.approx(
        _sklearn_cca(x, y, 1500, 1e-6), abs=1e-12)
