"""Read a .rrd back into {(entity_path, is_static): [record batches]} for the tests."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader


def read_chunks(path) -> dict[tuple[str, bool], list[pa.RecordBatch]]:
    out = defaultdict(list)
    for chunk in RrdReader(path).stream():
        out[(chunk.entity_path, chunk.is_static)].append(chunk.to_record_batch())
    return dict(out)


def column(batches: list[pa.RecordBatch], name: str) -> list:
    """Rows of column `name` across the batches (each row a python list or scalar), sorted by sim_time."""
    rows = []
    for b in batches:
        if name not in b.schema.names:
            continue
        times = b.column("sim_time").cast(pa.int64()).to_numpy() if "sim_time" in b.schema.names else None
        values = b.column(name).to_pylist()
        rows += list(zip(times if times is not None else [0] * len(values), values))
    rows.sort(key=lambda r: r[0])
    return [v for _, v in rows]


def times_s(batches: list[pa.RecordBatch]) -> np.ndarray:
    t = [b.column("sim_time").cast(pa.int64()).to_numpy() for b in batches if "sim_time" in b.schema.names]
    return np.sort(np.concatenate(t)) * 1e-9 if t else np.zeros(0)


def num_rows(batches) -> int:
    return sum(b.num_rows for b in batches)
