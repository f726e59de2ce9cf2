"""`dyna track --overlay`: the tracked body drawn over the photos, `track/overlay/<cam>/%06d.jpg`
(all frames, chosen frames, or the frames `track/body.npz` flags as fitting badly)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dynahuman_tools.body import load_body_model
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import StageError
from dynahuman_tools.overlay import write_overlays
from dynahuman_tools.track.evaluate import posed_bodies
from dynahuman_tools.track.io import BODY_FILE, TrackResult, read_track_result


def write_track_overlays(
    dataset: Dataset,
    *,
    frames: list[int] | None = None,
    cameras: list[str] | None = None,
    body_model_path: str | Path | None = None,
    flagged: bool = False,
) -> list[Path]:
    """Overlay JPEGs of the tracked body for `frames` (default all tracked) × `cameras`;
    `flagged`: only those of `frames` that body.npz flags (`frames_flagged`), possibly none."""
    result = read_track_result(dataset.root / BODY_FILE)
    tracked = [int(f) for f in result.frames]
    chosen = tracked if frames is None else [f for f in frames if f in set(tracked)]
    if flagged:
        marked = set(flagged_frames(result))
        chosen = [f for f in chosen if f in marked]
        if not chosen:
            return []
    if not chosen:
        raise StageError(f"none of the frames {frames} is tracked", path=dataset.root / BODY_FILE,
                         fix="pick frames of `track/body.npz`, or run `dyna track` on them")
    body = load_body_model(result.body_model, body_model_path or None,
                           recorded_path=result.body_model_path, recorded_in=dataset.root / BODY_FILE)
    rows = np.array([result.frame_index(f) for f in chosen])
    vertices = np.concatenate([out.vertices.numpy() for _, out in
                               posed_bodies(body, result.shape, result.pose[rows], result.transl[rows])])
    return write_overlays(dataset, chosen, vertices, body.faces.numpy(), cameras, stage="track")


def flagged_frames(result: TrackResult) -> list[int]:
    """The frames of `result` flagged for a residual far above the others (none in files
    written before the flag existed)."""
    flags = result.flags.get("frames_flagged", np.zeros(len(result.frames), bool))
    return [int(f) for f in result.frames[flags]]
