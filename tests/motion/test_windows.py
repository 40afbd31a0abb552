"""GENEA's windows of a motion sequence: every stride while a whole window fits."""
from __future__ import annotations

import numpy as np

from pipeline.motion.windows import sequence_windows, window_starts


def test_windows_every_stride_while_a_window_fits():
    assert window_starts(10, 4, 2).tolist() == [0, 2, 4, 6]  # 6..9 is the last whole window
    assert window_starts(3, 4, 2).tolist() == []
    seq = np.arange(20.0).reshape(10, 2)
    win = sequence_windows(seq, 4, 3)
    assert win.shape == (3, 4, 2) and win[1, 0].tolist() == [6.0, 7.0] and win[2, -1].tolist() == [18.0, 19.0]
    assert sequence_windows(seq[:2], 4, 2).shape == (0, 4, 2)
