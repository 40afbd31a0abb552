"""Read BEAT's semantic labels (the `.txt` files, stored in `annotations`) back as arrays per take."""
from __future__ import annotations

import numpy as np

from warehouse.store import Warehouse


def semantic_labels(wh: Warehouse, take_ids: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(starts s, ends s, scores) of every take's semantic labels in file order; takes without any get empties."""
    out = {tid: (np.zeros(0), np.zeros(0), np.zeros(0)) for tid in take_ids}
    if not take_ids:
        return out
    t = wh.connection().execute(
        "SELECT take_id, start_s, end_s, coalesce(score, 0.0) AS score FROM annotations WHERE kind = 'semantic' "
        "AND list_contains(?, take_id) ORDER BY take_id, label_index", [list(take_ids)]).fetchnumpy()
    ids = np.asarray(t["take_id"], dtype=object)
    for tid in np.unique(ids) if len(ids) else []:  # a handful of takes per speaker
        m = ids == tid
        out[str(tid)] = tuple(np.asarray(t[c][m], np.float64) for c in ("start_s", "end_s", "score"))
    return out
