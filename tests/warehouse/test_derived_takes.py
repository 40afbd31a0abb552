"""What an encoder has stored, found in one query per table (encode skips it without a task per take)."""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from warehouse.lake import Replace, commit
from warehouse.store import Warehouse


def _codes(wh: Warehouse, take_id: str, encoder_id: str, take_commit: str) -> pa.Table:
    return wh._rows("gesture_codes", pa.table({
        "take_id": [take_id] * 3, "code_index": pa.array([0, 1, 2], pa.int32()),
        "start_frame": pa.array([0, 8, 16], pa.int32()), "code": pa.array([5, 6, 7], pa.int16()),
        "encoder_id": [encoder_id] * 3, "take_commit_id": [take_commit] * 3}), 2)


def _phase(wh: Warehouse, take_id: str, encoder_id: str, take_commit: str) -> pa.Table:
    eight = pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(16, np.float32)), 8)
    return wh._rows("phase", pa.table({
        "take_id": [take_id] * 2, "frame": pa.array([0, 1], pa.int32()), "phase": eight, "frequency": eight,
        "amplitude": eight, "offset": eight, "encoder_id": [encoder_id] * 2, "take_commit_id": [take_commit] * 2}), 2)


def test_only_takes_stored_in_every_table_of_the_encoder_count(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    con = wh.connection(create=True)
    commit(con, [Replace("gesture_codes", pa.concat_tables([_codes(wh, "a", "vq-1", "c1"), _codes(wh, "b", "vq-1", "c2"),
                                                            _codes(wh, "a", "vq-2", "c1")])),
                 Replace("phase", _phase(wh, "a", "vq-1", "c1"))])
    assert wh.derived_takes(("gesture_codes",), "vq-1") == {("a", "c1"), ("b", "c2")}
    assert wh.derived_takes(("gesture_codes",), "vq-2") == {("a", "c1")}
    # b has codes but no phase rows: not done for an encoder that writes both
    assert wh.derived_takes(("gesture_codes", "phase"), "vq-1") == {("a", "c1")}
    assert wh.derived_takes(("gesture_codes",), "vq-3") == set()
