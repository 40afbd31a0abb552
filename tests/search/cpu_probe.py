"""What one process's search gives, for comparing processes that run numpy with different CPU features.

`python -m tests.search.cpu_probe` prints one JSON object: the enabled numpy CPU features, the codes of a
released search (SearchOptions.released()) and of a default one on a tie-heavy synthetic database, the
codes the released search gave when it used numpy's own default argsort (as it did before
pipeline.search.released_argsort), and digests of np.argsort and of released_argsort on tie-heavy arrays.
test_released_argsort.py runs it under NPY_DISABLE_CPU_FEATURES settings.
"""
from __future__ import annotations

import dataclasses
import json
from unittest import mock

import numpy as np

from pipeline.demo.synthetic_search import synthetic_database, synthetic_query
from pipeline.search import ranks
from pipeline.search.options import SearchOptions
from pipeline.search.qpgesture import MatchingDatabase, SearchQuery, search
from pipeline.search.released_argsort import released_argsort
from tests.search.argsort_cases import digest, tie_heavy_arrays

N_CODES = 512
SEED = 11


def tie_heavy_search() -> tuple[MatchingDatabase, SearchQuery]:
    """512 codes over 30 windows, units 0/1 (Levenshtein ties everywhere), 3 text vectors, a 2-window query."""
    rng = np.random.default_rng(SEED)
    base = synthetic_database(30, n_codes=N_CODES, seed=SEED, text_dim=16, signature_dim=6)
    vocab = rng.standard_normal((3, 16)).astype(np.float32)
    signatures = rng.integers(-1, 2, size=(N_CODES, 6)).astype(np.float32)  # L2 ties too
    db = dataclasses.replace(base, audio_units=(rng.random(base.audio_units.shape) < 0.2).astype(np.int16),
                             text=vocab[rng.integers(0, 3, size=base.codes.shape)], signatures=signatures)
    query = synthetic_query(8.0, seed=SEED + 1, text_dim=16)
    query = dataclasses.replace(query, audio_units=(rng.random(query.audio_units.shape) < 0.2).astype(np.int16),
                                text=vocab[rng.integers(0, 3, size=query.n_codes)])
    return db, query


def cpu_features() -> dict[str, bool]:
    """numpy's map of CPU features to whether this process may use them (NPY_DISABLE_CPU_FEATURES applied)."""
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__
    return dict(__cpu_features__)


def _numpy_first(score: np.ndarray, allowed: np.ndarray, k: int) -> np.ndarray:
    order = np.argsort(score)
    return order[allowed[order]][:k]


def probe() -> dict:
    """This process's answers (see the module docstring)."""
    db, query = tie_heavy_search()
    released = SearchOptions.released(seed=3)
    with mock.patch.object(ranks, "released_argsort", lambda x: np.argsort(x, axis=-1)), \
            mock.patch.object(ranks, "released_first", _numpy_first):
        numpy_codes = search(db, query, released).codes.tolist()
    arrays = tie_heavy_arrays()
    return {
        "features": sorted(name for name, on in cpu_features().items() if on),
        "released_codes": search(db, query, released).codes.tolist(),
        "default_codes": search(db, query).codes.tolist(),
        "numpy_argsort_codes": numpy_codes,
        "numpy_argsort": digest([np.argsort(a) for a in arrays]),
        "released_argsort": digest([released_argsort(a) for a in arrays]),
    }


if __name__ == "__main__":
    print(json.dumps(probe()))
