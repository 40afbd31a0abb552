"""A separate process that writes to or reads from a lake, for the concurrency tests (python -m ...)."""
from __future__ import annotations

import json
import sys
import time

import pyarrow as pa

from warehouse.lake import Replace, commit, connect_lake
from warehouse.location import LakeLocation


def words(take_id: str, speaker: int, n: int, commit_id: str) -> pa.Table:
    """n word rows of one take, as the words table holds them."""
    return pa.table({"take_id": [take_id] * n, "word_index": pa.array(range(n), pa.int32()),
                     "word": [f"w{i}" for i in range(n)], "start_s": [float(i) for i in range(n)],
                     "end_s": [i + 0.5 for i in range(n)], "commit_id": [commit_id] * n,
                     "speaker_id": pa.array([speaker] * n, pa.int32())})


def write(root: str, speaker: int, takes: int, rounds: int) -> None:
    """Commit `takes` takes of one speaker, replacing each take `rounds` times (3 or 7 rows in turn)."""
    con = connect_lake(LakeLocation.local(root), create=True)
    made = []
    for r in range(rounds):
        for t in range(takes):
            take_id = f"{speaker}_spk_0_{t}_{t}"
            n = 3 + (r % 2) * 4  # alternates 3 and 7 rows: a reader must never see another count
            made.append(commit(con, [Replace("words", words(take_id, speaker, n, f"c{r}"), "take_id = ?", (take_id,))],
                               f"writer {speaker} round {r}"))
    print(json.dumps({"done": True, "snapshots": made}))


def read(root: str, seconds: float) -> None:
    """Count each take's rows over and over for `seconds`, on one connection held open throughout."""
    con = connect_lake(LakeLocation.local(root))
    counts: set[int] = set()
    queries = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for (n,) in con.execute("SELECT count(*) FROM words GROUP BY take_id").fetchall():
            counts.add(int(n))
        queries += 1
    print(json.dumps({"counts": sorted(counts), "queries": queries}))


if __name__ == "__main__":
    mode, root, *rest = sys.argv[1:]
    if mode == "write":
        write(root, int(rest[0]), int(rest[1]), int(rest[2]))
    else:
        read(root, float(rest[0]))
