"""A port of QPGesture's released search loop, as a test oracle for `SearchOptions.released()`.

Written step by step from the logic of the released code (YoungSeng/QPGesture,
codebook/Speech2GestureMatching/GestureKNN.py: CodeKNN.init_code_phase, search_code_knn,
search_audio_cands, search_text_cands and predict_code_from_audio's loop over 4 s windows;
data_processing.load_db_codebook for the 11-tap wavvq features), on our MatchingDatabase and
SearchQuery. Plain loops and the released arithmetic: floats accumulated in steps of 398 / 30,
int() truncation, argsort().argsort() with numpy's default sort, strict `<` scans, sklearn's paired
cosine distances, Levenshtein distances of tap-symbol strings. It shares nothing with
pipeline/search/ but the input dataclasses and numpy 1.19's argsort
(pipeline.search.released_argsort): the released run's numpy was 1.19.5, and today's numpy orders
equal values differently on different CPUs, so `argsort` below stands for the released np.argsort.

What the port does not reproduce, because the released code cannot run there, raises
ReleasedCodeFails: a seed draw whose phase slice is shorter than the 5 frames the junction reads,
and a chosen code with no database position (the released code would emit nothing). The codebook
size is the database's (the released code hard-codes 512), and numpy.random.RandomState(seed)
stands for the released script's np.random.seed(123456).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np
from rapidfuzz.distance import Levenshtein  # the engine of python-Levenshtein, which the released code imports
from sklearn.metrics.pairwise import paired_distances

from pipeline.search.qpgesture import MatchingDatabase, SearchQuery
from pipeline.search.released_argsort import released_argsort

# constant.py
STEP_SZ = 4
NUM_FRAMES = 240
NUM_FRAMES_CODE = 30
NUM_AUDIO_FEAT_FRAMES = 6
# wavvq: 398 units per 4 s window
N_UNITS = 398


def argsort(values) -> np.ndarray:
    """np.argsort(np.array(values)) under the released run's numpy 1.19 (all its arrays here are float64)."""
    return released_argsort(np.asarray(values, dtype=np.float64))


class ReleasedCodeFails(RuntimeError):
    """The released code would crash (or emit nothing) on this input; `partial` holds what it emitted before."""

    partial: ReleasedOutput | None = None


def wavvq_features(units: np.ndarray) -> list[list[int]]:
    """Per unit u of one window: 11 tap symbols g0 * 320 + g1, as load_db_codebook + wavvq_distances('combine')."""
    interval = units.shape[0] / NUM_FRAMES_CODE  # FRAME_INTERVAL_vq
    n = units.shape[0]
    out = []
    for u in range(n):
        taps = []
        # the first block: copies pre-padded by int((5 - i) * interval) zeros, i = 0..5
        for i in range(NUM_AUDIO_FEAT_FRAMES):
            back = int((NUM_AUDIO_FEAT_FRAMES - i - 1) * interval)
            taps.append(units[u - back] if u - back >= 0 else (0, 0))
        # the second block: copies post-padded by int(i * interval) zeros, i = 1..5 (i = 0 is deleted)
        for i in range(1, NUM_AUDIO_FEAT_FRAMES):
            ahead = int(i * interval)
            taps.append(units[u + ahead] if u + ahead < n else (0, 0))
        out.append([int(g0) * 320 + int(g1) for g0, g1 in taps])  # reshape(-1, 2).T; ls[0] * 320 + ls[1]
    return out


def cosine(x: np.ndarray, y: np.ndarray) -> float:
    """sklearn paired cosine distance of two vectors, as the released code computes every cosine."""
    return float(paired_distances([np.ravel(x)], [np.ravel(y)], metric="cosine")[0])


def first_draw(seed: int, n_windows: int) -> tuple[int, int]:
    """The (window, unit) the released init_code_phase draws first from RandomState(seed)."""
    rs = np.random.RandomState(seed)
    return int(rs.randint(0, n_windows)), int(rs.randint(0, N_UNITS - NUM_FRAMES // NUM_FRAMES_CODE))


@dataclass
class ReleasedOutput:
    """Codes of every whole query window, and per step the emitted (window, code position, modality)."""

    codes: list[int] = field(default_factory=list)
    steps: list[tuple[int, int, str]] = field(default_factory=list)
    seed: tuple[int, int] | None = None


class ReleasedCodeKNN:
    """CodeKNN with use_wavvq=True, use_feature=True, use_freq forced on, desired_k = 0."""

    def __init__(self, db: MatchingDatabase, seed: int = 123456):
        self.code_train = db.codes.astype(np.int64)
        self.wavvq_train_feat = [wavvq_features(db.audio_units[w]) for w in range(db.n_windows)]
        self.phase_train = db.phase
        self.context_train = db.text
        self.codebook_size = db.n_codes
        self.c2s = {i: db.signatures[i] for i in range(self.codebook_size)}
        self.step_sz = N_UNITS / NUM_FRAMES_CODE  # use_wavvq: 398 / 30
        self.n_db_seq = db.n_windows
        self.n_db_frm = N_UNITS
        self.rs = np.random.RandomState(seed)
        # code_to_freq: 1 - count / total for codes of the training codes, 1 for codes never seen
        counts = Counter(self.code_train.flatten().tolist())
        total = sum(counts.values())
        self.freq_dist_cands = [1 - counts[i] / total if i in counts else 1 for i in range(self.codebook_size)]

    def init_code_phase(self, use_phase: bool):
        """A random database code, and with phase its 8 frames (the released code reads unit j as a frame)."""
        init_i = self.rs.randint(0, self.n_db_seq)
        init_j = self.rs.randint(0, self.n_db_frm - int(NUM_FRAMES / NUM_FRAMES_CODE))
        init_code = int(self.code_train[init_i, init_j // NUM_FRAMES_CODE])
        self.seed = (int(init_i), int(init_j))
        if not use_phase:
            return init_code, None
        phase_amp = self.phase_train[init_i, init_j:init_j + int(NUM_FRAMES / NUM_FRAMES_CODE)]
        if len(phase_amp) < 5:
            raise ReleasedCodeFails(f"seed unit {init_j} leaves {len(phase_amp)} phase frames; the junction needs 5")
        return init_code, phase_amp

    def search_audio_cands(self, clip_input: list[int]):
        """Per code: smallest Levenshtein distance over the database, its 4 codes and [window, unit]."""
        aud_dist_cands = [1e3] * self.codebook_size
        aud_index_cands = [[] for _ in range(self.codebook_size)]
        aux = [[] for _ in range(self.codebook_size)]
        for j in range(self.n_db_seq):
            k = 0
            while k < self.n_db_frm - STEP_SZ * self.step_sz:
                code = self.code_train[j, int(k / self.step_sz)]
                score = Levenshtein.distance(clip_input, self.wavvq_train_feat[j][int(k)])
                if score < aud_dist_cands[code]:
                    aud_dist_cands[code] = score
                    aud_index_cands[code] = self.code_train[j, int(k / self.step_sz):int(k / self.step_sz) + STEP_SZ]
                    aux[code] = [j, int(k), int(k / self.step_sz)]  # the third entry is only for the test's report
                k += self.step_sz
        return aud_dist_cands, aud_index_cands, aux

    def search_text_cands(self, clip_input: np.ndarray):
        """Per code: smallest cosine distance of contexts, its 4 codes and [window, frame 8p]."""
        txt_dist_cands = [1e3] * self.codebook_size
        txt_index_cands = [[] for _ in range(self.codebook_size)]
        aux = [[] for _ in range(self.codebook_size)]
        # the released code calls paired_distances once per position; one call per step gives the same rows
        rows = [(j, k) for j in range(self.n_db_seq) for k in range(0, 240 - STEP_SZ * 8, 8)]
        contexts = np.stack([self.context_train[j, k // 8] for j, k in rows])
        scores = paired_distances(np.repeat(np.asarray(clip_input)[None], len(rows), axis=0), contexts, metric="cosine")
        for (j, k), score in zip(rows, scores):
            code = self.code_train[j, k // 8]
            if score < txt_dist_cands[code]:
                txt_dist_cands[code] = score
                txt_index_cands[code] = self.code_train[j, (k // 8):(k // 8) + STEP_SZ]
                aux[code] = [j, k, k // 8]
        return txt_dist_cands, txt_index_cands, aux

    def candidate_phase(self, candidates_index: list[int]):
        """(first 8 frames, last 8 frames) of the 32 read at int(index / 398 * 240), as the released lookup."""
        if not candidates_index:
            raise ReleasedCodeFails("a chosen code has no database position: the released code emits nothing")
        f = int(candidates_index[1] / 398 * 240)
        candidates_phase = self.phase_train[candidates_index[0]][f:f + 32]
        return candidates_phase[:8], candidates_phase[-8:]

    def junction(self, prev_phase: np.ndarray, phase_amp: np.ndarray) -> float:
        """Cosine distance of (prev last 5 + cand first 3) vs (prev last 3 + cand first 5)."""
        return cosine(np.concatenate((prev_phase[-5:], phase_amp[:3]), axis=0),
                      np.concatenate((prev_phase[-3:], phase_amp[:5]), axis=0))

    def search_code_knn(self, clip_test: list[list[int]], clip_context: np.ndarray | None, seed_code, seed_phase,
                        use_aud: bool, use_txt: bool, use_phase: bool, out: ReleasedOutput):
        """One 4 s query window: 8 steps of 4 codes; returns (30 codes, the phase of every step)."""
        result, result_phase = [], []
        if seed_code is not None:
            init_code, init_phase_amp = seed_code, seed_phase
        else:
            init_code, init_phase_amp = self.init_code_phase(use_phase)
            out.seed = self.seed
        result.append(init_code)
        if use_phase:
            result_phase.append(init_phase_amp)

        def emit(index_cands, code, where, modality):
            if len(index_cands[code]) == 0:
                raise ReleasedCodeFails("a chosen code has no database position: the released code emits nothing")
            result.extend(int(c) for c in index_cands[code])
            out.steps.append((where[code][0], where[code][2], modality))

        i = 0
        while i < len(clip_test):
            pos_dist_cands = []
            for code in self.c2s:  # codes 0 .. codebook_size - 1
                if code == result[-1]:
                    pos_dist_cands.append(1e10000)  # inf: the previous code ranks last
                    continue
                pos_dist_cands.append(np.linalg.norm(self.c2s[result[-1]] - self.c2s[code]))
            pos_score = argsort(argsort(pos_dist_cands))
            freq_score = argsort(argsort(self.freq_dist_cands))
            pos_score = pos_score + freq_score * 0.05

            if use_txt:
                clip_context_ = clip_context[int(i / 398 * 30)]
                txt_dist_cands, txt_index_cands, aux_ = self.search_text_cands(clip_context_)
                txt_score = argsort(argsort(txt_dist_cands))
                combined_score_ = pos_score + txt_score
                combined_sorted_idx_ = argsort(combined_score_).tolist()
            if use_aud:
                clip_wavvq = clip_test[int(i)]
                aud_dist_cands, aud_index_cands, aux = self.search_audio_cands(clip_wavvq)
                aud_score = argsort(argsort(aud_dist_cands))
                combined_score = pos_score + aud_score
                combined_sorted_idx = argsort(combined_score).tolist()

            if not use_phase and use_txt and use_aud:
                combined_score = pos_score + aud_score + txt_score
                combined_sorted_idx = argsort(combined_score).tolist()
                if self.rs.rand() > 0.5:
                    emit(aud_index_cands, combined_sorted_idx[0], aux, "audio")
                else:
                    emit(txt_index_cands, combined_sorted_idx[0], aux_, "text")
            elif not use_phase and use_aud:
                emit(aud_index_cands, combined_sorted_idx[0], aux, "audio")
            elif not use_phase and use_txt:
                raise NotImplementedError("the released w/o-phase text-only branch emits audio candidates it never"
                                          " computed")
            elif use_phase and (use_aud != use_txt):  # w/o text, w/o audio: phase picks one of the top 2
                if use_aud:
                    order, where, index_cands, modality = combined_sorted_idx, aux, aud_index_cands, "audio"
                else:
                    order, where, index_cands, modality = combined_sorted_idx_, aux_, txt_index_cands, "text"
                tmp_distance, tmp_phase_amp = [], []
                for index in order[:2]:
                    phase_amp, last = self.candidate_phase(where[index])
                    tmp_distance.append(self.junction(result_phase[-1], phase_amp))
                    tmp_phase_amp.append(last)
                final_index = tmp_distance.index(min(tmp_distance))
                emit(index_cands, order[final_index], where, modality)
                result_phase.append(tmp_phase_amp[final_index])
            elif use_phase and use_aud and use_txt:
                tmp_distance, tmp_phase_amp = [], []
                for index, where in ((combined_sorted_idx[0], aux), (combined_sorted_idx_[0], aux_)):
                    phase_amp, last = self.candidate_phase(where[index])
                    tmp_distance.append(self.junction(result_phase[-1], phase_amp))
                    tmp_phase_amp.append(last)
                final_index = tmp_distance.index(min(tmp_distance))
                if final_index == 0:
                    emit(aud_index_cands, combined_sorted_idx[0], aux, "audio")
                else:
                    emit(txt_index_cands, combined_sorted_idx_[0], aux_, "text")
                result_phase.append(tmp_phase_amp[final_index])
            i += STEP_SZ * self.step_sz

        return result[1:1 + NUM_FRAMES_CODE], result_phase[1:]


def released_search(db: MatchingDatabase, query: SearchQuery, seed: int = 123456, use_aud: bool = True,
                    use_txt: bool = True, use_phase: bool = True) -> ReleasedOutput:
    """predict_code_from_audio's loop: every whole 4 s query window, seeded by the previous window's output."""
    knn = ReleasedCodeKNN(db, seed)
    out = ReleasedOutput()
    motion_output, phase_output = [], []
    try:
        for i in range(query.n_codes // NUM_FRAMES_CODE):  # the released test data holds whole windows only
            clip_context = query.text[i * NUM_FRAMES_CODE:(i + 1) * NUM_FRAMES_CODE] if use_txt else None
            pred_motion, pred_phase = knn.search_code_knn(
                wavvq_features(query.audio_units[i]), clip_context,
                seed_code=motion_output[-1][-1] if i > 0 else None,
                seed_phase=phase_output[-1][-1] if i > 0 and use_phase else None,
                use_aud=use_aud, use_txt=use_txt, use_phase=use_phase, out=out)
            motion_output.append(pred_motion)
            phase_output.append(pred_phase)
            out.codes.extend(pred_motion)
    except ReleasedCodeFails as failure:
        failure.partial = out  # the steps emitted before the one the released code fails at
        raise
    return out
