"""`dyna view`: serve the 4D Gaussian viewer for a dynamize output (or a render-ggd export).

    site = prepare_site("demo_out")            # ply/<method>/ → .dstream, cached outside it
    server = make_server(site, port=8000)      # 127.0.0.1 only, local Host names only
    server.serve_forever()
    write_static_html(site, "avatar.html")     # one self-contained file, data embedded

The page is `static/index.html` with the config JSON, the bundled `static/viewer.js`
(built from `viewer/` by `make setup`) and, for static HTML, the streams and video as
base64 blocks, each followed by a call that moves the page's progress bar while it is
parsed (`embedded_blocks`).

Viewing never writes into the folder shown: streams are cached under `cache_root()`,
`$AVATARDYN_CACHE/viewer/` (default `~/.cache/avatardyn/viewer/`), one folder per viewed
folder (a hash of its resolved path), one file per sequence and content fingerprint. They
are converted with the viewer's scale floor (`stream.SCALE_FLOOR`: the Gaussians' scales
along the surface ≥ 0.55 × their spacing, so the surface shows closed when zoomed in).
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
import os
import re
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import write_text

from . import stream as streams

STATIC = Path(__file__).resolve().parent / "static"
BUNDLE = STATIC / "viewer.js"
HOST = "127.0.0.1"
# Host headers the server answers: a page of another site that rebinds its DNS name to
# 127.0.0.1 sends its own name, so refusing other names keeps it from reading the data.
LOCAL_HOST_HEADER = re.compile(r"(127\.0\.0\.1|localhost|\[::1\])(:\d{1,5})?", re.IGNORECASE)
LABELS = {"ours": "ours (dynamized)", "static_lbs": "static avatar + LBS"}
ORDER = ["ours", "static_lbs"]  # shown first, then compared against; other methods follow
DEFAULT_FPS = 30.0
# Raw bytes per embedded base64 block of a static page (a multiple of 3, so each block
# decodes on its own): the page's progress bar moves once per block while it is parsed.
EMBED_BLOCK_BYTES = 3 * 2**19


@dataclass
class Site:
    """What the page shows: the streams, the texture video and the camera presets."""

    root: Path
    streams: dict[str, Path]
    config: dict
    video: Path | None = None
    files: dict[str, Path] = field(default_factory=dict)  # URL path → file served


def require_bundle() -> Path:
    """The built viewer bundle; DynaError with the build command when it is missing."""
    if not BUNDLE.is_file():
        raise DynaError("the viewer's JavaScript bundle is not built", path=BUNDLE,
                        fix="run `make setup` (or `cd viewer && npm ci && npm run build`)")
    return BUNDLE


def find_sequences(root: str | Path) -> dict[str, Path]:
    """Per-frame `.ply` folders under `root`, keyed by method: `ply/<method>/` of dynamize,
    `ply/` of render-ggd (as "decoder") or `root` itself when it holds the `.ply` files."""
    root = Path(root)
    ply = root / "ply"
    found = {}
    if ply.is_dir():
        methods = [p for p in sorted(ply.iterdir()) if p.is_dir() and any(p.glob("*.ply"))]
        found = {p.name: p for p in methods}
        if not found and any(ply.glob("*.ply")):
            found = {"decoder": ply}
    elif any(root.glob("*.ply")):
        found = {root.name or "gaussians": root}
    if not found:
        raise DynaError("no per-frame Gaussians found (expected ply/<method>/%06d.ply or ply/%06d.ply)",
                        path=root, fix="pass a `dyna dynamize` output or a `dyna render-ggd` export")
    rank = {name: ORDER.index(name) if name in ORDER else len(ORDER) for name in found}
    return dict(sorted(found.items(), key=lambda kv: (rank[kv[0]], kv[0])))


def cache_root() -> Path:
    """Folder of the viewer's stream cache: `$AVATARDYN_CACHE/viewer`, else
    `~/.cache/avatardyn/viewer`."""
    base = os.environ.get("AVATARDYN_CACHE")
    return (Path(base) if base else Path.home() / ".cache" / "avatardyn") / "viewer"


def site_cache_dir(root: str | Path) -> Path:
    """The cache folder of the streams of `root`: `cache_root()/<hash of its resolved path>`."""
    key = hashlib.sha256(str(Path(root).resolve()).encode()).hexdigest()[:16]
    return cache_root() / key


def stream_cache_path(ply_dir: Path, cache_dir: Path, name: str, fps: float) -> Path:
    """`cache_dir/<name>-<fingerprint>.dstream`: the fingerprint hashes the fps, the scale
    floor and every `.ply`'s name, size and mtime, so a changed, added or removed frame (or
    another floor) gives a new stream."""
    plys = streams.frame_plys(ply_dir)
    fingerprint = hashlib.sha256(repr((fps, streams.SCALE_FLOOR,
                                       [(p.name, p.stat().st_size, p.stat().st_mtime_ns)
                                        for p in plys])).encode()).hexdigest()[:16]
    return cache_dir / f"{name}-{fingerprint}.dstream"


def cached_stream(ply_dir: Path, cache_dir: Path, name: str, fps: float) -> Path:
    """`stream_cache_path(...)`, converted from `ply_dir` with the viewer's scale floor
    (`stream.SCALE_FLOOR`) unless present; the older streams of `name` are deleted."""
    cache = stream_cache_path(ply_dir, cache_dir, name, fps)
    if not cache.is_file():
        streams.convert(ply_dir, cache, fps, scale_floor=streams.SCALE_FLOOR)
        for old in cache_dir.glob("*.dstream"):
            if old != cache and old.stem.rsplit("-", 1)[0] == name:
                old.unlink(missing_ok=True)
    return cache


def prepare_site(root: str | Path, cache_dir: str | Path | None = None,
                 methods: list[str] | None = None) -> Site:
    """Convert every sequence of `root` (or only `methods`) to a stream, cached in
    `cache_dir` (default `site_cache_dir(root)`, never inside `root`), and build the page
    config: sequences, fps, texture video, camera presets."""
    root = Path(root)
    if not root.is_dir():
        raise DynaError("not a folder", path=root, fix="pass a dynamize output folder")
    require_bundle()
    cache_dir = Path(cache_dir) if cache_dir is not None else site_cache_dir(root)
    fps = _fps(root)
    sequences = find_sequences(root)
    if methods is not None:
        unknown = sorted(set(methods) - set(sequences))
        if unknown:
            raise DynaError(f"no per-frame Gaussians of {unknown} (found {sorted(sequences)})",
                            path=root / "ply", fix="choose from the methods found")
        sequences = {name: sequences[name] for name in methods}
    paths = {name: cached_stream(ply_dir, cache_dir, name, fps)
             for name, ply_dir in sequences.items()}
    video = root / "textures" / "preview.mp4"
    video = video if video.is_file() else None
    first = next(iter(paths.values()))
    box = streams.frame_boxes(first)[0]
    config = {
        "title": f"dyna view · {root.resolve().name}",
        "fps": fps,
        "sequences": [{"name": n, "label": LABELS.get(n, n), "url": f"data/{n}.dstream",
                       "bytes": p.stat().st_size} for n, p in paths.items()],
        "video": {"url": "data/texture.mp4", "bytes": video.stat().st_size} if video else None,
        "views": camera_views(root / "cameras.json", box),
    }
    config["bytes"] = sum(s["bytes"] for s in config["sequences"]) + (
        config["video"]["bytes"] if video else 0)  # what the progress bar counts
    files = {f"/data/{n}.dstream": p for n, p in paths.items()}
    if video:
        files["/data/texture.mp4"] = video
    return Site(root, paths, config, video, files)


def camera_views(cameras_json: Path, box: np.ndarray) -> list[dict]:
    """Presets for the page: one per camera of `cameras_json` (when present), then a front
    view framing `box` [2, 3]. Each: name, position, target, up, vertical fov (degrees).
    The page keeps each one's direction, up and fov and sets its distance itself: so that
    the box of the whole sequence fits its 3D pane's aspect (viewer/src/main.js)."""
    center = box.mean(0)
    views = []
    if cameras_json.is_file():
        from dynahuman_tools.calib.cameras_json import read_cameras_json

        for name, cam in read_cameras_json(cameras_json).items():
            eye = -cam.R.T @ cam.t
            forward = cam.R.T @ np.array([0.0, 0.0, 1.0])
            depth = max(float(np.dot(center - eye, forward)), 0.1)
            views.append(_view(name, eye, eye + depth * forward, -cam.R.T @ np.array([0.0, 1.0, 0.0]),
                               math.degrees(2.0 * math.atan(cam.height / (2.0 * cam.fy)))))
    return views + [_front_view(box)]


def _front_view(box: np.ndarray) -> dict:
    """Looking at the box's centre along a horizontal axis, the tallest axis up. Z-up bodies
    (Anny) face −Y, Y-up bodies (SMPL-X) face +Z: the camera stands in front of them."""
    extent = box[1] - box[0]
    up_axis = int(np.argmax(extent))
    up = np.eye(3)[up_axis]
    facing = {2: -np.eye(3)[1], 1: np.eye(3)[2], 0: np.eye(3)[2]}[up_axis]
    fov = 35.0
    distance = 0.65 * float(extent.max()) / math.tan(math.radians(fov) / 2) + 0.5 * float(extent.min())
    center = box.mean(0)
    return _view("front", center + distance * facing, center, up, fov)


def _view(name: str, eye, target, up, fov: float) -> dict:
    return {"name": name, "position": [float(v) for v in eye], "target": [float(v) for v in target],
            "up": [float(v) for v in up], "fov": float(fov)}


def _fps(root: Path) -> float:
    meta = root / "dynamize.json"
    if meta.is_file():
        fps = json.loads(meta.read_text(encoding="utf-8")).get("fps")
        if isinstance(fps, int | float) and fps > 0:
            return float(fps)
    return DEFAULT_FPS


def page_html(site: Site, *, embed: bool) -> str:
    """The page: served (`embed=False`, data fetched from /data/) or self-contained (the
    streams and video as base64 blocks, see `embedded_config`; the bundle inlined)."""
    if embed:
        config, data_blocks = embedded_config(site)
        script = f"<script>{_inline_safe(require_bundle().read_text(encoding='utf-8'))}</script>"
    else:
        config, data_blocks = site.config, ""
        script = '<script src="viewer.js"></script>'
    template = (STATIC / "index.html").read_text(encoding="utf-8")
    return (template.replace("{{TITLE}}", html.escape(config["title"]))
            .replace("{{CONFIG}}", _inline_safe(json.dumps(config)))
            .replace("{{DATA}}", data_blocks).replace("{{SCRIPT}}", script))


def embedded_config(site: Site) -> tuple[dict, str]:
    """The config of a self-contained page, whose streams and video point at their base64
    blocks (`embedded_blocks`: ids `stream-<name>-<k>`, `video-<k>`), and those blocks."""
    config = dict(site.config)
    files = [(entry, f"stream-{entry['name']}", site.streams[entry["name"]])
             for entry in config["sequences"]]
    if site.video is not None:
        files.append((config["video"], "video", site.video))
    blocks, done, entries = [], 0, []
    for entry, block_id, path in files:
        data = path.read_bytes()
        blocks += embedded_blocks(data, block_id, done)
        done += len(data)
        entries.append({**entry, "url": None, "embed": {
            "id": block_id, "blocks": -(-len(data) // EMBED_BLOCK_BYTES), "block_bytes": EMBED_BLOCK_BYTES}})
    config["sequences"] = entries[:len(config["sequences"])]
    if site.video is not None:
        config["video"] = entries[-1]
    return config, "\n".join(blocks)


def embedded_blocks(data: bytes, block_id: str, done: int) -> list[str]:
    """`data` as `<script id="{block_id}-{k}" type="application/octet-stream">` base64 blocks
    of `EMBED_BLOCK_BYTES`, each followed by `dynaProgress(bytes so far)` (`done`: the bytes
    embedded before), which moves the progress bar while the page is parsed."""
    blocks = []
    for k, start in enumerate(range(0, len(data), EMBED_BLOCK_BYTES)):
        chunk = data[start:start + EMBED_BLOCK_BYTES]
        blocks.append(f'<script id="{block_id}-{k}" type="application/octet-stream">'
                      f"{base64.b64encode(chunk).decode('ascii')}</script>"
                      f"<script>dynaProgress({done + start + len(chunk)})</script>")
    return blocks


def write_static_html(site: Site, out: str | Path) -> Path:
    """Write one self-contained HTML file (bundle, streams and video embedded), atomically."""
    out = Path(out)
    write_text(out, page_html(site, embed=True))
    return out


def _inline_safe(text: str) -> str:
    """Text that cannot close or comment out the <script> element it is placed in."""
    return re.sub(r"</(script)", r"<\\/\1", text, flags=re.IGNORECASE).replace("<!--", "<\\!--")


def make_server(site: Site, port: int = 8000) -> ThreadingHTTPServer:
    """An HTTP server on 127.0.0.1:`port` (0 picks a free port) serving the page and data
    to requests whose Host header is local (`LOCAL_HOST_HEADER`; others get 403)."""
    page = page_html(site, embed=False).encode("utf-8")
    routes = {"/": (page, "text/html; charset=utf-8"),
              "/index.html": (page, "text/html; charset=utf-8")}
    files = {"/viewer.js": (require_bundle(), "text/javascript; charset=utf-8")}
    files.update({url: (path, "video/mp4" if url.endswith(".mp4") else "application/octet-stream")
                  for url, path in site.files.items()})

    class Handler(BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (http.server's naming)
            url = self.path.split("?", 1)[0]
            if not LOCAL_HOST_HEADER.fullmatch(self.headers.get("Host", "")):
                self.send_error(403, "Host must be 127.0.0.1, localhost or [::1]")
                return
            if url in routes:
                body, kind = routes[url]
            elif url in files:
                body, kind = files[url][0].read_bytes(), files[url][1]
            else:
                self.send_error(404)
                return
            self.send_response(200)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, format, *args):  # requests are not worth a console line each
            pass

    try:
        return ThreadingHTTPServer((HOST, port), Handler)
    except OSError as err:
        raise DynaError(f"cannot listen on {HOST}:{port} ({err.strerror})",
                        fix="pass another --port (or 0 for any free port)") from None
