"""Viewer stream size, load time and frame time: 40k Gaussians × 100 frames in headless chromium.

The sequence: a 1.7 m tall figure of 40k Gaussians (Z-up) whose lower 40 % (a "skirt")
swings about the vertical axis, rotating and stretching its Gaussians every frame, the rest
standing still. Measures

- stream bytes per Gaussian per frame (file size / N·F, static colour block included) and
  the quantisation error of the round trip (position mm, rotation deg, scale %),
- `.ply` folder → stream conversion time per frame (10 frames written as INRIA .ply; the
  viewer's scale floor included, as `dyna view` converts),
- in chromium on SwiftShader (CPU WebGL2, 960×720 unless --size): load time (navigation →
  first sorted frame drawn, the whole stream preloaded), draw time (one animation frame while paused),
  frame time (set a new frame → Spark has re-sorted and drawn it: several draws), JS decode
  time per frame and the frame rate reached when playing at 30 fps (playback draws every
  animation frame and does not wait for the sort; SwiftShader's draw time bounds it).

Repeats the page load; reports median/min/max. Writes `bench/results/viewer.json`.

    PYTHONPATH=. python bench/bench_viewer.py [--repeats 3] [--gaussians 40000] [--frames 100]
        [--size 960x720]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from avatardyn_models.gaussians import Gaussians, write_ply  # noqa: E402
from avatardyn_models.viewer import server as viewer_server  # noqa: E402
from avatardyn_models.viewer import stream  # noqa: E402
from dynahuman_tools.io import write_json  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
PLAY_SECONDS = 6


def skirt_sequence(n: int, n_frames: int, fps: float = 30.0, seed: int = 0) -> stream.Frames:
    """A still upper body and a swinging lower 40 % of `n` Gaussians over `n_frames` frames."""
    rng = np.random.default_rng(seed)
    height = rng.uniform(0.0, 1.7, n)
    angle = rng.uniform(0, 2 * np.pi, n)
    radius = 0.12 + 0.08 * np.sin(height * 3.0) + rng.normal(0, 0.01, n)
    rest = np.c_[radius * np.cos(angle), radius * np.sin(angle), height].astype(np.float32)
    quats = rng.normal(size=(n, 4)).astype(np.float32)
    scales = np.exp(rng.uniform(-5.5, -4.0, (n, 3))).astype(np.float32)
    rgba = np.c_[rng.uniform(0.2, 0.9, (n, 3)), np.full(n, 0.95)].astype(np.float32)
    skirt = height < 0.4 * 1.7
    sway = (0.4 * 1.7 - height[skirt]) / (0.4 * 1.7)  # hem moves most
    means, rots, sizes = [], [], []
    for f in range(n_frames):
        turn = 0.5 * np.sin(2 * np.pi * f / 40.0) * sway
        c, s = np.cos(turn), np.sin(turn)
        m, q, sc = rest.copy(), quats.copy(), scales.copy()
        m[skirt, 0] = c * rest[skirt, 0] - s * rest[skirt, 1]
        m[skirt, 1] = s * rest[skirt, 0] + c * rest[skirt, 1]
        half = np.c_[np.cos(turn / 2), np.zeros((len(turn), 2)), np.sin(turn / 2)]
        q[skirt] = _quat_mul(half, quats[skirt])
        sc[skirt] *= (1.0 + 0.2 * np.abs(np.sin(turn)))[:, None]
        means.append(m)
        rots.append(q)
        sizes.append(sc)
    quats_all = np.stack(rots)
    quats_all /= np.linalg.norm(quats_all, axis=-1, keepdims=True)
    return stream.Frames(np.stack(means), quats_all.astype(np.float32), np.stack(sizes),
                         np.repeat(rgba[None], n_frames, 0), list(range(n_frames)), fps)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], 1)


def conversion_seconds_per_frame(frames: stream.Frames, folder: Path, count: int = 10) -> float:
    """Write `count` frames as `.ply`, time `stream.convert` on them (with the viewer's
    scale floor), per frame."""
    ply = folder / "ply_convert"
    for f in range(count):
        write_ply(Gaussians(*(torch.from_numpy(np.ascontiguousarray(a)) for a in (
            frames.means[f], frames.quats[f], frames.scales[f], frames.rgba[f, :, 3],
            frames.rgba[f, :, :3]))), ply / f"{f:06d}.ply")
    t = time.perf_counter()
    stream.convert(ply, folder / "convert.dstream", scale_floor=stream.SCALE_FLOOR)
    return (time.perf_counter() - t) / count


def browser_timings(root: Path, repeats: int, size: tuple[int, int]) -> dict:
    """Load, frame and playback timings of the served viewer in headless chromium."""
    from browser import chromium_page

    site = viewer_server.prepare_site(root, cache_dir=root / "cache")
    server = viewer_server.make_server(site, port=0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    url = f"http://127.0.0.1:{server.server_address[1]}/"
    loads, page_loads, draw_ms, frame_ms, decode_ms, fps = [], [], [], [], [], []
    try:
        with chromium_page(*size) as page:
            renderer = None
            for _ in range(repeats):
                t = time.perf_counter()
                page.goto(url)
                page.wait_for_function("window.viewerReady === true || window.viewerError",
                                       timeout=300_000)
                loads.append(time.perf_counter() - t)
                page_loads.append(page.evaluate("window.viewer.loadMs()") / 1000.0)
                renderer = page.evaluate("window.viewer.rendererInfo()")["renderer"]
                draw_ms.append(page.evaluate("window.viewer.drawMs(10)"))
                frame_ms.append(page.evaluate("window.viewer.timeFrames(10)"))
                page.evaluate("window.viewer.setFrame(0)")
                page.evaluate("window.viewer.play(1)")
                page.wait_for_timeout(1000 * PLAY_SECONDS)
                played = page.evaluate("window.viewer.framesPlayed()")
                decode_ms.append(page.evaluate("window.viewer.decodeMs()"))
                page.evaluate("window.viewer.pause()")
                fps.append(played / PLAY_SECONDS)
            outside = list(page.outside_requests)
    finally:
        server.shutdown()
        server.server_close()
    return {"renderer": renderer, "load_s": _stats(loads), "page_load_s": _stats(page_loads),
            "draw_ms": _stats(draw_ms), "frame_ms": _stats(frame_ms), "decode_ms": _stats(decode_ms),
            "playback_fps_at_30": _stats(fps), "outside_requests": outside}


def _stats(values: list[float | None]) -> dict | None:
    """Median/min/max of the measured values (None: nothing happened in that repeat)."""
    values = [v for v in values if v is not None]
    if not values:
        return None
    return {"median": float(statistics.median(values)), "min": float(min(values)),
            "max": float(max(values)), "n": len(values)}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--gaussians", type=int, default=40000)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--size", default="960x720", help="viewport WIDTHxHEIGHT")
    args = ap.parse_args(argv)
    viewer_server.require_bundle()
    frames = skirt_sequence(args.gaussians, args.frames)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        # prepare_site finds ply/ours (empty stand-ins) and reuses the stream written at
        # their cache path, so the page loads the skirt sequence without 100 .ply files
        (root / "ply" / "ours").mkdir(parents=True)
        for f in range(args.frames):
            (root / "ply" / "ours" / f"{f:06d}.ply").touch()
        path = viewer_server.stream_cache_path(root / "ply" / "ours", root / "cache", "ours",
                                               frames.fps)
        path.parent.mkdir()
        t = time.perf_counter()
        stream.write_stream(frames, path)
        write_s = time.perf_counter() - t
        error = stream.quantisation_error(frames, stream.read_stream(path))
        res = {"gaussians": args.gaussians, "frames": args.frames,
               "stream_bytes": path.stat().st_size,
               "bytes_per_gaussian_frame": stream.bytes_per_gaussian_frame(path),
               "write_stream_s": write_s, "quantisation_error": error,
               "ply_to_stream_s_per_frame": conversion_seconds_per_frame(frames, root),
               "viewport": args.size,
               **browser_timings(root, args.repeats, tuple(int(v) for v in args.size.split("x")))}
    print(f"stream: {res['bytes_per_gaussian_frame']:.2f} B/Gaussian/frame "
          f"({res['stream_bytes'] / 1e6:.1f} MB), error max: "
          f"{error['position_mm']['max']:.3f} mm, {error['rotation_deg']['max']:.2f}°, "
          f"{error['scale_pct']['max']:.2f} % scale; .ply→stream "
          f"{res['ply_to_stream_s_per_frame'] * 1000:.0f} ms/frame")
    print(f"{'chromium (' + res['renderer'][:40] + ')':<52} {'median':>8} {'min':>8} {'max':>8}")
    for key, unit in (("load_s", "s"), ("page_load_s", "s"), ("draw_ms", "ms"), ("frame_ms", "ms"),
                      ("decode_ms", "ms"), ("playback_fps_at_30", "fps")):
        s = res[key] or {"median": float("nan"), "min": float("nan"), "max": float("nan")}
        print(f"  {key + ' (' + unit + ')':<50} {s['median']:8.2f} {s['min']:8.2f} {s['max']:8.2f}")
    write_json(RESULTS / "viewer.json", res)
    return res


if __name__ == "__main__":
    main()
