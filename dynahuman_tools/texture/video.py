"""The texture video on disk (`textures/`): its index, validity mask and `TextureVideo` reader.

    textures/index.json    resolution, body model + topology id, layers, colour space,
                           compression, dtype, frames, identity file
    textures/%06d.exr      one EXR per frame (layers `color.RGB`, `normal.XYZ`, `weight.Y`)
    textures/valid.png     uint8, 255 = valid texel (constant per topology + resolution)
    textures/identity.exr  the identity texture, same layers

    video = TextureVideo("data/subject01/textures", body=load_body_model("anny"))
    clip = video.window(0, 16)      # torch [16, 6, R, R]: color RGB, normal XYZ

The synthetic capture's `gt/textures/` folder has the same layout, so the reader serves
ground truth too.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import write_bytes, write_json
from dynahuman_tools.texture.exr import read_exr_planes

INDEX = "index.json"
VALID = "valid.png"
IDENTITY = "identity.exr"
DEFAULT_LAYERS = ("color", "normal")
_EMBED_FIX = "run `dyna embed-textures DATASET` to (re)write the texture video"


@dataclass
class TextureIndex:
    """`textures/index.json`: what every frame file of the texture video holds."""

    resolution: int
    body_model: str
    topology_id: str
    frames: list[int]
    layers: dict[str, list[str]] = field(
        default_factory=lambda: {"color": list("RGB"), "normal": list("XYZ"), "weight": ["Y"]})
    color_space: str = "srgb"
    color_space_note: str = ("color = sRGB (the images' encoding), solved in linear light; "
                             "normal = posed unit normals in the root joint's frame; weight = "
                             "Σ pixel weight × bilinear weight of the photo samples per texel "
                             "(0: unobserved, colour filled from its surroundings)")
    compression: str = "zip"
    dtype: str = "float16"
    uv_origin: str = "bottom-left (texel row = (1 - v) * R)"
    identity: str | None = IDENTITY
    identity_note: str = ""
    valid_texels: int | None = None

    def frame_path(self, folder: str | Path, frame: int) -> Path:
        return Path(folder) / f"{int(frame):06d}.exr"

    def channels(self, layers: Sequence[str]) -> int:
        return sum(len(self.layers[name]) for name in layers)


def write_texture_index(folder: str | Path, index: TextureIndex) -> Path:
    """Write `index.json` atomically; returns its path."""
    path = Path(folder) / INDEX
    write_json(path, asdict(index))
    return path


def read_texture_index(folder: str | Path) -> TextureIndex:
    """Read `<folder>/index.json`; DynaError naming the file when missing or malformed."""
    path = Path(folder) / INDEX
    if not path.is_file():
        raise DynaError("no texture index", path=path, fix=_EMBED_FIX)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        known = {k: v for k, v in data.items() if k in TextureIndex.__dataclass_fields__}
        index = TextureIndex(**known)
        index.resolution = int(index.resolution)
        index.frames = [int(f) for f in index.frames]
        index.layers = {str(k): [str(c) for c in v] for k, v in index.layers.items()}
    except (json.JSONDecodeError, TypeError, ValueError, AttributeError) as e:
        raise DynaError(f"not a valid texture index ({e})", path=path, fix=_EMBED_FIX) from None
    return index


def write_valid_mask(folder: str | Path, valid: np.ndarray) -> Path:
    """`valid.png` (uint8, 255 = valid texel), atomically."""
    path = Path(folder) / VALID
    ok, buf = cv2.imencode(".png", valid.astype(np.uint8) * 255)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode the {valid.shape} validity mask")
    write_bytes(path, buf.tobytes())
    return path


def write_generated_textures(folder: str | Path, body, frames: Sequence[int], color: torch.Tensor,
                             normal: torch.Tensor, identity: torch.Tensor, valid: np.ndarray,
                             note: str) -> list[Path]:
    """A generated texture video in the `textures/` layout: per frame color [T,3,R,R] and
    normal [T,3,R,R] (sRGB / unit root-frame normals), the identity [6,R,R], valid [R,R].
    Frames are written first and the index last, so a folder with an index is complete."""
    from dynahuman_tools.texture.exr import write_exr

    folder = Path(folder)
    R = int(color.shape[-1])
    paths = []
    for f, c, n in zip(frames, color, normal):
        path = folder / f"{int(f):06d}.exr"
        write_exr(path, {"color": c.permute(1, 2, 0).numpy(), "normal": n.permute(1, 2, 0).numpy()})
        paths.append(path)
    write_exr(folder / IDENTITY, {"color": identity[:3].permute(1, 2, 0).numpy(),
                                  "normal": identity[3:6].permute(1, 2, 0).numpy()})
    write_valid_mask(folder, valid)
    write_texture_index(folder, TextureIndex(
        resolution=R, body_model=body.name, topology_id=body.topology_id,
        frames=[int(f) for f in frames], layers={"color": list("RGB"), "normal": list("XYZ")},
        valid_texels=int(valid.sum()), identity_note=note))
    return paths


def read_valid_mask(folder: str | Path) -> np.ndarray:
    """[R, R] bool from `<folder>/valid.png`."""
    path = Path(folder) / VALID
    mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) if path.is_file() else None
    if mask is None:
        raise DynaError("texel validity mask missing or unreadable", path=path, fix=_EMBED_FIX)
    return mask > 127


class TextureVideo:
    """Random access to a texture video folder as torch tensors.

    folder: a `textures/` folder (or a synthetic capture's `gt/textures/`).
    body: the `BodyModel` in use; its topology must be the index's (else DynaError).
    resolution: the texture resolution expected (None: whatever the index says).
    layers: which layers to stack, in order (default color + normal: C = 6).
    prefetch: frames to read ahead on a background thread after each access (0: off);
        sequential `window` calls then find their frames already decoded.

    `video[i]` is frame position i (not the frame number: see `frames`) → [C, R, R]
    float32; `window(start, length)` → [T, C, R, R]. A frame file that is missing or
    whose size disagrees with the index raises DynaError naming it.
    """

    def __init__(
        self,
        folder: str | Path,
        body=None,
        *,
        resolution: int | None = None,
        layers: Sequence[str] = DEFAULT_LAYERS,
        prefetch: int = 0,
    ):
        self.folder = Path(folder)
        self.index = read_texture_index(self.folder)
        self.layers = tuple(layers)
        self._check(body, resolution)
        self.frames = list(self.index.frames)
        missing = [f for f in self.frames if not self.index.frame_path(self.folder, f).is_file()]
        if missing:
            raise DynaError(
                f"{len(missing)} frame file(s) listed in {INDEX} are missing, first "
                f"{self.index.frame_path(self.folder, missing[0]).name}",
                path=self.index.frame_path(self.folder, missing[0]),
                fix=f"{_EMBED_FIX} (finished frames are kept)")
        self.prefetch = int(prefetch)
        self._pool = ThreadPoolExecutor(max_workers=1) if self.prefetch > 0 else None
        self._pending: OrderedDict[int, Future] = OrderedDict()
        self._lock = threading.Lock()

    @property
    def resolution(self) -> int:
        return self.index.resolution

    @property
    def channels(self) -> int:
        return self.index.channels(self.layers)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> torch.Tensor:
        """Frame at position `i` (negative counts from the end) → [C, R, R] float32."""
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame position {i} out of range for a {n}-frame texture video")
        i %= n
        if self._pool is None:
            return self._read(i)
        future = self._take(i)
        self._schedule(range(i + 1, min(i + 1 + self.prefetch, n)))
        return future.result()

    def window(self, start: int, length: int) -> torch.Tensor:
        """Frames at positions start … start+length−1 → [T, C, R, R] float32."""
        if length < 1 or start < 0 or start + length > len(self):
            raise IndexError(f"window({start}, {length}) exceeds the {len(self)}-frame video")
        if self._pool is not None:
            self._schedule(range(start, start + length))
        return torch.stack([self[i] for i in range(start, start + length)])

    def frame(self, frame: int) -> torch.Tensor:
        """The texture of frame number `frame` → [C, R, R]."""
        if frame not in self.frames:
            raise KeyError(f"frame {frame} is not in the texture video ({self.folder / INDEX})")
        return self[self.frames.index(frame)]

    def identity(self) -> torch.Tensor:
        """The identity texture → [C, R, R]."""
        if not self.index.identity:
            raise DynaError("the index names no identity texture", path=self.folder / INDEX,
                            fix=_EMBED_FIX)
        return self._decode(self.folder / self.index.identity)

    def valid(self) -> torch.Tensor:
        """[R, R] bool texel validity mask."""
        return torch.from_numpy(read_valid_mask(self.folder))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> TextureVideo:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check(self, body, resolution: int | None) -> None:
        path = self.folder / INDEX
        if body is not None and self.index.topology_id != body.topology_id:
            raise DynaError(
                f"texture video of topology '{self.index.topology_id}' "
                f"({self.index.body_model}) does not match the body model in use "
                f"('{body.topology_id}', {body.name})", path=path,
                fix="use the body model the textures were embedded with, or re-embed them "
                "with `dyna embed-textures` for this body model")
        if resolution is not None and int(resolution) != self.index.resolution:
            raise DynaError(
                f"texture video is {self.index.resolution}², expected {int(resolution)}²",
                path=path, fix=f"re-embed with `dyna embed-textures --resolution {resolution}` "
                "or ask for the resolution on disk")
        unknown = [name for name in self.layers if name not in self.index.layers]
        if unknown:
            raise DynaError(f"no layer(s) {unknown}; the index lists {sorted(self.index.layers)}",
                            path=path, fix="ask for layers the texture video holds")

    def _read(self, i: int) -> torch.Tensor:
        return self._decode(self.index.frame_path(self.folder, self.frames[i]))

    def _decode(self, path: Path) -> torch.Tensor:
        planes = read_exr_planes(path, self.layers)
        R = self.index.resolution
        if planes.shape[1:] != (R, R):
            raise DynaError(f"texture is {planes.shape[2]}x{planes.shape[1]}, the index says {R}²",
                            path=path, fix=_EMBED_FIX)
        return torch.from_numpy(planes)

    def _take(self, i: int) -> Future:
        with self._lock:
            future = self._pending.pop(i, None)
        return future if future is not None else self._pool.submit(self._read, i)

    def _schedule(self, positions) -> None:
        with self._lock:
            for p in positions:
                if p not in self._pending:
                    self._pending[p] = self._pool.submit(self._read, p)
            # Keep at most a few windows' worth of decoded frames.
            while len(self._pending) > max(4 * self.prefetch, 64):
                self._pending.popitem(last=False)[1].cancel()
