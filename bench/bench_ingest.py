"""Throughput of `dyna ingest`: frames × views per second for a JPEG-folder and an mp4 capture.

The capture (default 8 cameras × 30 frames at 512²) is a textured background with a moving
figure plus sensor noise, so JPEG/h264 sizes are realistic. It is written once in the
`folders` layout (one folder of JPEGs or one h264 mp4 per camera, cameras.json, PNG
masks), then ingested into a fresh dataset per run (JPEG q95 output), with copied masks
or none, on 1 and 2 worker processes. Reports the median of `--repeats` runs with min/max.
Writes `bench/results/ingest.json`.

    PYTHONPATH=. python bench/bench_ingest.py [--cameras 8] [--frames 30] [--size 512] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _timing import repeat

from dynahuman_tools.calib import write_cameras_json
from dynahuman_tools.camera import look_at
from dynahuman_tools.dataset.images import write_mask, write_rgb
from dynahuman_tools.ingest import ingest, write_video
from dynahuman_tools.io import write_json

RESULTS = Path(__file__).resolve().parent / "results"


def make_capture(root: Path, n_cams: int, n_frames: int, size: int) -> None:
    """Write `root/jpeg/` (JPEG folders) and `root/mp4/` (h264 videos), both with masks."""
    rng = np.random.default_rng(0)
    cams = {}
    for i in range(n_cams):
        a = 2 * np.pi * i / n_cams
        eye = np.array([3 * np.cos(a), 3 * np.sin(a), 1.3])
        cams[f"cam{i:02d}"] = look_at(f"cam{i:02d}", eye, np.array([0, 0, 1.0]), np.array([0, 0, 1.0]),
                                      focal=size * 1.2, width=size, height=size)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    for kind in ("jpeg", "mp4"):
        write_cameras_json(cams, root / kind / "cameras.json")
    for k, name in enumerate(cams):
        wall = np.stack([128 + 60 * np.sin(12 * xx + k), 100 + 50 * np.cos(9 * yy), 90 + 40 * xx], -1)
        frames = []
        for f in range(n_frames):
            cx = 0.35 + 0.3 * f / max(1, n_frames - 1)
            mask = ((xx - cx) / 0.12) ** 2 + ((yy - 0.55) / 0.35) ** 2 <= 1
            img = wall.copy()
            img[mask] = (200 + 30 * np.sin(40 * yy[mask]))[:, None] * np.array([1.0, 0.45, 0.35])
            img = np.clip(img + rng.normal(0, 3, img.shape), 0, 255).astype(np.uint8)
            frames.append(img)
            write_rgb(root / "jpeg" / name / f"{f:06d}.jpg", img, quality=92)
            for kind in ("jpeg", "mp4"):
                write_mask(root / kind / "masks" / name / f"{f:06d}.png", mask)
        write_video(root / "mp4" / f"{name}.mp4", frames, fps=30, codec="libx264", options={"crf": "18"})


def time_runs(src: Path, out: Path, repeats: int, **kw) -> dict:
    """Median/min/max wall time of `repeats` fresh ingests, after one untimed warm-up run
    (first imports, codec initialisation, page cache)."""
    seconds, ds = repeat(lambda: ingest(src, out, format="folders", calib=src / "cameras.json",
                                        progress=False, **kw),
                         repeats, warmup=1, setup=lambda: shutil.rmtree(out, ignore_errors=True))
    views = len(ds.frames) * len(ds.camera_names)
    return {**seconds, "frame_views": views,
            "frame_views_per_s_median": views / seconds["median_s"],
            "frame_views_per_s_best": views / seconds["min_s"]}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory(prefix="bench-ingest-") as tmp:
        tmp = Path(tmp)
        make_capture(tmp / "src", args.cameras, args.frames, args.size)
        runs = {}
        for kind in ("jpeg", "mp4"):
            for masks in ("none", "copy"):
                for workers in args.workers:
                    key = f"{kind}_masks-{masks}_workers-{workers}"
                    runs[key] = time_runs(tmp / "src" / kind, tmp / "out", args.repeats,
                                          masks=masks, workers=workers)
                    print(f"{key:32s} {runs[key]['frame_views_per_s_median']:8.1f} frame·views/s "
                          f"(median {runs[key]['median_s']:.2f} s, min {runs[key]['min_s']:.2f}, "
                          f"max {runs[key]['max_s']:.2f})")
    result = {
        "cameras": args.cameras, "frames": args.frames, "size": args.size, "repeats": args.repeats,
        "cores": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
        "load_average_1min": os.getloadavg()[0],
        "output": "JPEG q95", "runs": runs,
    }
    RESULTS.mkdir(exist_ok=True)
    write_json(RESULTS / "ingest.json", result)
    return result


if __name__ == "__main__":
    main()
