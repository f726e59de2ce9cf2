"""Chunks of a sequence and their blending: linear ramps across each overlap.

Chunks have `chunk` rows (the last ones are spread so that all are full length) and
neighbours share at least `overlap` rows; a sequence shorter than a chunk is one chunk.
Across an overlap the earlier chunk's weight falls linearly while the later one's rises
(weights sum to 1 per row), so neither chunk's end frames, which are the least constrained
in time, decide a row alone and the blended sequence has no step where chunks hand over.
"""

from __future__ import annotations

import math

import numpy as np


def chunk_ranges(num_rows: int, chunk: int, overlap: int) -> list[tuple[int, int]]:
    """[(start, stop)] row ranges of chunks of `chunk` rows covering `num_rows`, overlapping by
    at least `overlap` rows, starts spread evenly; one range if `num_rows <= chunk`."""
    if num_rows <= chunk:
        return [(0, num_rows)]
    count = math.ceil((num_rows - overlap) / (chunk - overlap))
    starts = np.round(np.linspace(0, num_rows - chunk, count)).astype(int)
    return [(int(s), int(s) + chunk) for s in starts]


def blend_weights(ranges: list[tuple[int, int]], num_rows: int) -> np.ndarray:
    """[C, R] weight of each chunk per row: 1 inside, ramps (i + 1) / (k + 1) across an
    overlap of k rows, 0 outside; columns sum to 1."""
    weights = np.zeros((len(ranges), num_rows))
    rows = np.arange(num_rows)
    for c, (start, stop) in enumerate(ranges):
        before = ranges[c - 1][1] - start if c > 0 else 0
        after = stop - ranges[c + 1][0] if c + 1 < len(ranges) else 0
        rise = (rows - start + 1) / (max(before, 0) + 1)
        fall = (stop - rows) / (max(after, 0) + 1)
        inside = (rows >= start) & (rows < stop)
        weights[c] = np.where(inside, np.clip(np.minimum(rise, fall), 0.0, 1.0), 0.0)
    return weights / weights.sum(0, keepdims=True)


def blend_chunks(chunks: list[np.ndarray], ranges: list[tuple[int, int]], num_rows: int) -> np.ndarray:
    """Per-chunk arrays [stop − start, ...] → one [num_rows, ...] array (`blend_weights`)."""
    weights = blend_weights(ranges, num_rows)
    out = np.zeros((num_rows, *chunks[0].shape[1:]), dtype=np.float64)
    for w, values, (start, stop) in zip(weights, chunks, ranges):
        out[start:stop] += w[start:stop].reshape(-1, *([1] * (values.ndim - 1))) * values
    return out.astype(chunks[0].dtype)


def border_rows(ranges: list[tuple[int, int]]) -> np.ndarray:
    """Rows r (transition r → r + 1) inside or at the edges of an overlap."""
    rows = set()
    for (_, stop), (start, _) in zip(ranges[:-1], ranges[1:]):
        rows.update(range(max(start - 1, 0), stop))
    return np.array(sorted(rows), dtype=int)
