"""The close-up panel of a dynamize report: zoomed crops at the elbows, the torso and the
knees of every method beside the reference, and the wrinkle band of the texture videos.

    section = closeup_section(out, manifest, camera="cam00", reference_textures="gt/textures")

Files, written under OUT/closeup/ (the report embeds them; the JSON lets anyone check a
crop against the joint it follows):

    <region>.mp4        one H.264 video per region: a label bar over one 160² tile per method
                        (manifest order, the reference last), one video frame per motion frame
    closeup.json        camera, frames, methods, tile layout, per region and frame the joint's
                        pixel position and its crop box [x0, y0, side] in the render
    wrinkle_band.png    the fold band of the texture residual, generated (top) vs reference
                        (bottom), a few frames, one grey scale for both

Crops follow the joints of `OUT/joints.npz` (the posed body's markers, see
`dynamize.pipeline.write_joints`) projected into the camera; a crop's side is `CROP_FRACTION`
of the subject's height in the image (its projected markers, eyes to heels, median over the
frames), the same for every frame and method, so the tiles stay in scale while they play.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import torch

from avatardyn_models.dynamize.pipeline import JOINTS, METHOD_LABELS
from dynahuman_tools.camera import Camera
from dynahuman_tools.errors import DynaError
from dynahuman_tools.io import read_npz, write_bytes, write_json

from .embed import png_bytes
from .model import Image, Section, Video, VideoRow

# region → the markers whose mean it follows
REGIONS = {
    "left_elbow": ("left_elbow",),
    "right_elbow": ("right_elbow",),
    "torso": ("left_shoulder", "right_shoulder", "left_hip", "right_hip"),
    "left_knee": ("left_knee",),
    "right_knee": ("right_knee",),
}
CROP_FRACTION = 0.2
TILE = 160
LABEL_BAR = 20
BAND_FRAMES = 4
BAND_TILE = 192
FOLDER = "closeup"


def closeup_section(out: str | Path, manifest: dict, camera: str,
                    reference_textures: str | Path | None = None) -> Section:
    """The close-up section (module docstring); writes its files under OUT/closeup/."""
    out = Path(out)
    if not (out / JOINTS).is_file():
        return Section("Close-ups", f"No {JOINTS} in {out}: re-run `dyna dynamize` to get the close-ups.")
    videos = write_closeups(out, manifest, camera)
    labels = [manifest["labels"].get(m, METHOD_LABELS.get(m, m)) for m in manifest["methods"]]
    items = [VideoRow([Video(path, region.replace("_", " ")) for region, path in videos.items()],
                      "left to right in each video: " + ", ".join(labels), columns=1)]
    band = _wrinkle_band_image(out, manifest["frames"], reference_textures)
    if band is not None:
        write_bytes(out / FOLDER / "wrinkle_band.png", png_bytes(band))
        items.append(Image(out / FOLDER / "wrinkle_band.png", "wrinkle band (fold-scale band-pass of the texture residual): "
                                 "generated (top) vs reference (bottom), same grey scale"))
    text = (f"Camera {camera}; crops of {CROP_FRACTION:.0%} of the subject's height around the projected "
            "joints, every method in the same crop; the videos play in sync.")
    return Section("Close-ups", text, items)


def write_closeups(out: Path, manifest: dict, camera: str) -> dict[str, Path]:
    """Write OUT/closeup/<region>.mp4 and closeup.json; → {region: video path}."""
    from dynahuman_tools.ingest.video import write_video

    frames, methods = manifest["frames"], manifest["methods"]
    cameras = _frame_cameras(out, camera, frames)
    markers = _markers(out / JOINTS, frames)
    side = crop_side(markers, cameras)
    pixels = {r: np.stack([cam.project(markers[r][k][None])[0] for k, cam in enumerate(cameras)])
              for r in REGIONS}
    boxes = {r: [crop_box(p, side, cameras[k].width, cameras[k].height) for k, p in enumerate(pixels[r])]
             for r in REGIONS}
    header = _label_bar([manifest["labels"].get(m, METHOD_LABELS.get(m, m)) for m in methods])
    tiles = {r: [] for r in REGIONS}
    for k, frame in enumerate(frames):
        renders = [_read_render(out / "renders" / m / camera / f"{frame:06d}.png") for m in methods]
        for r in REGIONS:
            row = np.concatenate([_crop(image, boxes[r][k]) for image in renders], 1)
            tiles[r].append(np.concatenate([header, row], 0))
    folder = out / FOLDER
    fps = max(1, round(manifest.get("fps", 30)))
    videos = {}
    for r in REGIONS:
        videos[r] = folder / f"{r}.mp4"
        write_video(videos[r], np.stack(tiles[r]), fps=fps)
    write_json(folder / "closeup.json", {
        "camera": camera, "frames": frames, "methods": methods, "tile": TILE, "label_bar": LABEL_BAR,
        "side": side, "regions": {r: {"markers": list(REGIONS[r]), "pixels": pixels[r].round(2).tolist(),
                                      "boxes": boxes[r]} for r in REGIONS}})
    return videos


def _frame_cameras(out: Path, camera: str, frames: list[int]) -> list[Camera]:
    """The render camera of every frame: the fixed one of cameras.json, or the orbit's."""
    from dynahuman_tools.calib import read_cameras_json

    if (out / "cameras.json").is_file():
        return [read_cameras_json(out / "cameras.json")[camera]] * len(frames)
    orbit = json.loads((out / "orbit.json").read_text(encoding="utf-8"))
    return [Camera.from_dict(name, d) for name, d in orbit["cameras"].items()]


def _markers(path: Path, frames: list[int]) -> dict[str, np.ndarray]:
    """{region: [F,3] world} and "all": [F,K,3] (every marker), for the manifest's frames."""
    fix = "re-run `dyna dynamize` (it writes joints.npz beside the renders)"
    data = read_npz(path, fix=fix, keys={"frames", "names", "world"})
    names, world = [str(n) for n in data["names"]], data["world"].astype(np.float64)
    rows = {int(f): i for i, f in enumerate(data["frames"])}
    missing = [f for f in frames if f not in rows]
    if missing:
        raise DynaError(f"joints.npz has no frame {missing[0]} of the renders", path=path, fix=fix)
    world = world[[rows[f] for f in frames]]
    out = {"all": world}
    for region, wanted in REGIONS.items():
        if not set(wanted) <= set(names):
            raise DynaError(f"joints.npz lacks the markers {sorted(set(wanted) - set(names))}", path=path, fix=fix)
        out[region] = world[:, [names.index(n) for n in wanted]].mean(1)
    return out


def crop_side(markers: dict[str, np.ndarray], cameras: list[Camera]) -> int:
    """The crop side in pixels: `CROP_FRACTION` of the median projected height of all
    markers, at least 8 pixels and at most the image's smaller side."""
    heights = [np.ptp(cam.project(markers["all"][k])[:, 1]) for k, cam in enumerate(cameras)]
    limit = min(min(c.width, c.height) for c in cameras)
    return int(np.clip(round(CROP_FRACTION * float(np.median(heights))), 8, limit))


def crop_box(centre: np.ndarray, side: int, width: int, height: int) -> list[int]:
    """[x0, y0, side]: the square of `side` pixels centred on `centre`, shifted to lie inside
    the image (a joint near or past the border keeps a full crop)."""
    x0 = int(np.clip(round(centre[0] - side / 2), 0, width - side))
    y0 = int(np.clip(round(centre[1] - side / 2), 0, height - side))
    return [x0, y0, side]


def _read_render(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise DynaError("render missing or unreadable", path=path, fix="re-run `dyna dynamize`")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _crop(image: np.ndarray, box: list[int]) -> np.ndarray:
    x0, y0, side = box
    return cv2.resize(image[y0:y0 + side, x0:x0 + side], (TILE, TILE), interpolation=cv2.INTER_CUBIC)


def _label_bar(labels: list[str]) -> np.ndarray:
    """[LABEL_BAR, TILE·M, 3] black bar with each method's label over its tile."""
    bar = np.zeros((LABEL_BAR, TILE * len(labels), 3), np.uint8)
    for i, label in enumerate(labels):
        cv2.putText(bar, label[:26], (i * TILE + 4, LABEL_BAR - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.36,
                    (255, 255, 255), 1, cv2.LINE_AA)
    return bar


def _wrinkle_band_image(out: Path, frames: list[int], reference: str | Path | None) -> np.ndarray | None:
    """[2·T, F·T, 3] uint8: the fold band of generated vs reference texture residuals at
    `BAND_FRAMES` frames, or None without a reference texture video."""
    if not reference or not (Path(reference) / "index.json").is_file():
        return None
    from dynahuman_tools.texture.video import TextureVideo

    with TextureVideo(out / "textures", layers=("color",)) as ours, \
            TextureVideo(reference, layers=("color",)) as ref:
        shared = [f for f in frames if f in ours.frames and f in ref.frames]
        picks = shared[:: max(1, len(shared) // BAND_FRAMES)][:BAND_FRAMES]
        if not picks:
            return None
        scale = ours.resolution
        bands = [fold_band(video, picks, video.resolution / scale) for video in (ours, ref)]
    norm = max(float(np.percentile(np.abs(b[:, m]), 99)) for b, m in bands) or 1.0
    rows = [np.concatenate([_band_tile(b[i], m, norm) for i in range(len(picks))], 1) for b, m in bands]
    return np.concatenate(rows, 0)


def fold_band(video, frames: list[int], texel_scale: float) -> tuple[np.ndarray, np.ndarray]:
    """([T,R,R] luminance of the fold-band residual, [R,R] valid mask) of a texture video at
    `frames`; the band (`DEFAULT_FOLD_BAND`, in the generated texture's texels) is scaled by
    `texel_scale` so both videos are filtered at the same size on the body."""
    from avatardyn_models.metrics.wrinkles import DEFAULT_FOLD_BAND, band_sigmas, masked_blur

    mask = video.valid()
    residual = torch.stack([video.frame(f) for f in frames]).double() - video.identity().double()[None]
    lo, hi = band_sigmas((DEFAULT_FOLD_BAND[0] * texel_scale, DEFAULT_FOLD_BAND[1] * texel_scale))
    band = masked_blur(residual, mask, lo) - masked_blur(residual, mask, hi)
    return band.mean(1).numpy(), mask.numpy()


def _band_tile(band: np.ndarray, mask: np.ndarray, norm: float) -> np.ndarray:
    """Signed band as grey (mid grey = 0, ±`norm` = white/black), black outside the texture."""
    grey = np.where(mask, 0.5 + 0.5 * np.clip(band / norm, -1.0, 1.0), 0.0)
    tile = cv2.resize((grey * 255 + 0.5).astype(np.uint8), (BAND_TILE, BAND_TILE), interpolation=cv2.INTER_NEAREST)
    return np.repeat(tile[..., None], 3, 2)

