"""Training samples of the decoder: (dataset, frame, views) → texture input, posed body, crops.

    source = GGDSource.open("data/s01", textures="data/s01/textures", body_source="auto")
    data = GGDData([source], resolution=128, val_cameras=4, views=2)
    sample = data.sample(generator)      # FrameSample: input [6,R,R], body, view crops

Each source is one dataset with
- a texture video folder (`<dataset>/textures` written by `dyna embed-textures`, or a
  synthetic capture's `gt/textures`): frame textures (colour + root-normalized normals) and
  the identity texture (for the static-texture baseline);
- the posed body per frame: `track/body.npz` (+ `deform/cloth.npz`), or a synthetic
  capture's `gt/` (`body_source="gt"`), via `dynahuman_tools.texture.posed`;
- images + masks, cropped around the person (a square window, the same size for all views
  of a sample so they render as one batch), background replaced by a colour.

Textures larger than the decoder's resolution are area-averaged over valid texels (the
resolution must divide the texture's). Cameras are split once: `val_cameras` evenly
spaced cameras are held out for validation, the rest train.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor

from avatardyn_models.gaussians import CameraBatch
from dynahuman_tools.camera import Camera
from dynahuman_tools.dataset import Dataset
from dynahuman_tools.errors import DynaError
from dynahuman_tools.texture.posed import load_body_sequence
from dynahuman_tools.texture.video import INDEX, TextureVideo

POSE_BATCH = 32


@dataclass
class ViewBatch:
    """V views of one frame, cropped to size × size: cameras (crop intrinsics, undistorted),
    image [V,S,S,3] in [0,1] (sRGB, as on disk), mask [V,S,S,1] in {0,1}, names [V]."""

    cameras: CameraBatch
    image: Tensor
    mask: Tensor
    names: list[str]

    @property
    def size(self) -> int:
        return int(self.image.shape[1])

    def target(self, background: Tensor) -> Tensor:
        """[V,S,S,3] images with the background replaced by `background` [V,3] or [3]."""
        bg = background.reshape(-1, 1, 1, 3)
        return self.image * self.mask + bg * (1.0 - self.mask)


@dataclass
class FrameSample:
    """One training/validation sample: decoder input [6,R,R], posed vertices [V,3] and
    joint transforms [J,4,4], the views, and where it came from (for error messages)."""

    source: str
    frame: int
    input: Tensor
    vertices: Tensor
    transforms: Tensor
    views: ViewBatch

    def describe(self) -> str:
        return f"dataset {self.source}, frame {self.frame}, cameras {self.views.names}"


def textures_missing_error(dataset_root: Path, folder: Path) -> DynaError:
    return DynaError(
        f"the dataset has no texture video ({folder / INDEX} not found)", path=folder,
        fix=f"run `dyna embed-textures {dataset_root}` first, or pass --textures to a texture "
        "folder (e.g. a `dyna synth` capture's gt/textures)")


def downsample_texture(texture: Tensor, valid: Tensor, resolution: int) -> Tensor:
    """[C,Rt,Rt] texture, [Rt,Rt] bool validity → [C,R,R], averaging valid texels only.

    Normal channels (3:6) are re-normalised. R must divide Rt.
    """
    rt = texture.shape[-1]
    if rt == resolution:
        return texture
    if rt % resolution:
        raise ValueError(f"texture resolution {rt} is not a multiple of {resolution}")
    k = rt // resolution
    w = valid.to(texture.dtype)[None]
    num = torch.nn.functional.avg_pool2d(texture * w, k)
    den = torch.nn.functional.avg_pool2d(w, k)
    out = num / den.clamp_min(1e-6)
    if out.shape[0] >= 6:
        out[3:6] = torch.nn.functional.normalize(out[3:6], dim=0) * (den > 0)
    return out


class GGDSource:
    """One dataset's frames for decoder training (see the module docstring).

    name: label in logs; weight: its sampling weight among sources.
    """

    def __init__(self, dataset: Dataset, textures: TextureVideo, body_seq, *, name: str,
                 weight: float = 1.0, frames: list[int] | None = None):
        self.dataset = dataset
        self.textures = textures
        self.body = body_seq.body
        self.name = name
        self.weight = float(weight)
        have = set(textures.frames) & {int(f) for f in body_seq.frames} & set(dataset.frames)
        wanted = sorted(have) if frames is None else [f for f in frames if f in have]
        if not wanted:
            raise DynaError(
                f"no frame has a texture, a posed body and images (textures: "
                f"{len(textures.frames)}, body: {len(body_seq.frames)}, dataset: "
                f"{len(dataset.frames)} frames)", path=textures.folder,
                fix="embed textures for the tracked frames (`dyna embed-textures`)")
        self.frames = wanted
        self._vertices, self._transforms = _pose_all(body_seq, wanted)
        self._valid = textures.valid()
        self._identity: Tensor | None = None

    @classmethod
    def open(cls, dataset: str | Path, *, textures: str | Path | None = None,
             body_source: str = "auto", gt_path: str | Path | None = None, weight: float = 1.0,
             frames: list[int] | None = None, name: str | None = None,
             body_model_path: str | Path | None = None) -> GGDSource:
        """Open a dataset's texture video and posed bodies; DynaError naming what's missing.

        textures: the texture folder (default `<dataset>/textures`); body_source: auto |
        track | deform | gt (a synthetic capture's exact GT; `gt_path` = its `gt/` folder,
        default the ingest source's); body_model_path: the SMPL-X model file given in this
        run (default: the one tracked with, if an .npz).
        """
        ds = Dataset.open(dataset)
        folder = Path(textures) if textures is not None else ds.root / "textures"
        if not (folder / INDEX).is_file():
            raise textures_missing_error(ds.root, folder)
        seq = load_body_sequence(ds, body_source, gt_path, body_model_path)
        video = TextureVideo(folder, seq.body, layers=("color", "normal"))
        return cls(ds, video, seq, name=name or ds.root.name, weight=weight, frames=frames)

    @property
    def texture_resolution(self) -> int:
        return self.textures.resolution

    def decoder_input(self, frame: int, resolution: int, kind: str) -> Tensor:
        """[6,R,R] decoder input: the frame's texture ("dynamic"), or the identity texture's
        colour with the frame's normals ("static", the baseline)."""
        texture = downsample_texture(self.textures.frame(frame), self._valid, resolution)
        if kind == "dynamic":
            return texture
        from .baseline import static_texture_input

        if self._identity is None:
            self._identity = self.textures.identity()
        identity = downsample_texture(self._identity, self._valid, resolution)
        return static_texture_input(identity, texture)

    def posed(self, frame: int) -> tuple[Tensor, Tensor]:
        """(vertices [V,3], transforms [J,4,4]) of `frame`."""
        i = self.frames.index(frame)
        return self._vertices[i], self._transforms[i]

    def views(self, frame: int, cameras: list[str], *, scale: float = 1.0, pad: int = 4) -> ViewBatch:
        """Crops of `cameras` at `frame`: one square size for all (the largest mask box + pad),
        each centred on its own mask box, images resized by `scale` first."""
        cams = [self.dataset.cameras[name] for name in cameras]
        images, masks, boxes, crop_cams = [], [], [], []
        for name, cam in zip(cameras, cams):
            img, mask, cam = _load_view(self.dataset, name, frame, cam, scale)
            images.append(img)
            masks.append(mask)
            crop_cams.append(cam)
            boxes.append(_mask_box(mask, name, frame, self.dataset))
        size = max(max(b[2] - b[0], b[3] - b[1]) for b in boxes) + 2 * pad
        size = min(size, min(min(c.width, c.height) for c in crop_cams))
        size -= size % 2
        out_img, out_mask, viewmats, Ks = [], [], [], []
        for img, mask, cam, box in zip(images, masks, crop_cams, boxes):
            x0 = _window_start((box[0] + box[2]) / 2, size, cam.width)
            y0 = _window_start((box[1] + box[3]) / 2, size, cam.height)
            out_img.append(img[y0:y0 + size, x0:x0 + size])
            out_mask.append(mask[y0:y0 + size, x0:x0 + size])
            K = cam.K.copy()
            K[0, 2] -= x0
            K[1, 2] -= y0
            viewmats.append(cam.world_to_camera)
            Ks.append(K)
        image = torch.from_numpy(np.stack(out_img)).float() / 255.0
        mask = torch.from_numpy(np.stack(out_mask)[..., None].astype(np.float32))
        batch = CameraBatch(torch.as_tensor(np.stack(viewmats), dtype=torch.float32),
                            torch.as_tensor(np.stack(Ks), dtype=torch.float32))
        return ViewBatch(batch, image, mask, list(cameras))


def _pose_all(seq, frames: list[int]) -> tuple[Tensor, Tensor]:
    """Posed vertices [F,V,3] and transforms [F,J,4,4] of `frames` (cloth included)."""
    verts, transforms = [], []
    shape = torch.as_tensor(seq.shape, dtype=torch.float32).reshape(1, -1)
    for start in range(0, len(frames), POSE_BATCH):
        chunk = frames[start:start + POSE_BATCH]
        rows = [seq.index(f) for f in chunk]
        disp = None
        if seq.cloth is not None:
            disp = seq.cloth[[_cloth_row(seq, f) for f in chunk]]
            if seq.static is not None:
                disp = disp + seq.static
            disp = torch.as_tensor(disp, dtype=torch.float32)
        with torch.no_grad():
            out = seq.body(torch.as_tensor(seq.pose[rows], dtype=torch.float32), shape,
                           torch.as_tensor(seq.transl[rows], dtype=torch.float32), disp)
        verts.append(out.vertices.float())
        transforms.append(out.transforms.float())
    return torch.cat(verts), torch.cat(transforms)


def _cloth_row(seq, frame: int) -> int:
    rows = np.flatnonzero(seq.cloth_frames == frame)
    if rows.size == 0:
        raise DynaError(f"frame {frame} has no cloth displacements", path=seq.cloth_path,
                        fix="re-run the stage that wrote this file over all frames")
    return int(rows[0])


def _load_view(dataset: Dataset, name: str, frame: int, cam: Camera, scale: float):
    """(image [H,W,3] uint8, mask [H,W] bool, camera) undistorted and resized by `scale`."""
    img = dataset.read_image(name, frame)
    mask = dataset.read_mask(name, frame).astype(np.uint8) * 255
    if cam.has_distortion:
        img = cam.undistort_image(img)
        mask = cam.undistort_image(mask, cv2.INTER_NEAREST)
        cam = cam.undistorted()
    if scale != 1.0:
        w, h = max(1, round(cam.width * scale)), max(1, round(cam.height * scale))
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_AREA)
        cam = cam.resized(w, h)
    return img, mask > 127, cam


def _mask_box(mask: np.ndarray, name: str, frame: int, dataset: Dataset) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    if xs.size == 0:
        raise DynaError(f"the mask of camera '{name}' frame {frame} is empty",
                        path=dataset.mask_path(name, frame),
                        fix="exclude this camera (--cameras) or re-make the masks")
    return int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1


def _window_start(center: float, size: int, extent: int) -> int:
    return int(min(max(round(center - size / 2), 0), extent - size))


def split_cameras(names: list[str], val_cameras: int | list[str]) -> tuple[list[str], list[str]]:
    """(train, val) cameras: `val_cameras` evenly spaced names held out, or those named."""
    if isinstance(val_cameras, list):
        unknown = sorted(set(val_cameras) - set(names))
        if unknown:
            raise DynaError(f"validation camera(s) {unknown} are not in the dataset ({names})",
                            fix="name cameras listed in cameras.json")
        val = list(val_cameras)
    else:
        count = int(val_cameras)
        if count >= len(names):
            raise DynaError(f"{count} validation cameras leave none of the {len(names)} for "
                            "training", fix="hold out fewer cameras (--val-cameras)")
        val = [names[round((i + 0.5) * len(names) / count) % len(names)] for i in range(count)]
    return [n for n in names if n not in val], val


class GGDData:
    """Sources, mixed by weight, with a fixed train/validation camera split.

    resolution: decoder resolution R; kind: "dynamic" | "static" decoder input; views:
    cameras per sample; val_cameras: how many (or which) cameras are held out; image_scale:
    images are resized by it before cropping; val_frame_step: validation uses every k-th
    frame of each source.
    """

    def __init__(self, sources: list[GGDSource], *, resolution: int, kind: str = "dynamic",
                 views: int = 2, val_cameras: int | list[str] = 2, image_scale: float = 1.0,
                 val_frame_step: int = 10):
        if not sources:
            raise ValueError("GGDData needs at least one source")
        topologies = {s.body.topology_id for s in sources}
        if len(topologies) > 1:
            raise DynaError(f"the datasets use different body topologies {sorted(topologies)}",
                            fix="train one decoder per body topology")
        for s in sources:
            if s.texture_resolution < resolution or s.texture_resolution % resolution:
                raise DynaError(
                    f"textures are {s.texture_resolution}², the decoder is {resolution}²: the "
                    "decoder resolution must divide the texture resolution",
                    path=s.textures.folder / INDEX,
                    fix=f"use --resolution {s.texture_resolution} (or a divisor of it)")
        self.sources = sources
        self.resolution = int(resolution)
        self.kind = kind
        self.views = int(views)
        self.image_scale = float(image_scale)
        self.val_frame_step = int(val_frame_step)
        self.splits = {s.name: split_cameras(s.dataset.camera_names, val_cameras) for s in sources}
        for s in sources:
            train = self.splits[s.name][0]
            if len(train) < self.views:
                raise DynaError(f"dataset {s.name} has {len(train)} training cameras, fewer than "
                                f"--views {self.views}", path=s.dataset.root,
                                fix="lower --views or --val-cameras")
        self.weights = torch.tensor([s.weight for s in sources], dtype=torch.float64)
        if not bool((self.weights > 0).any()):
            raise DynaError("all dataset mixing weights are zero", fix="give positive --mix weights")

    @property
    def body(self):
        return self.sources[0].body

    def sample(self, generator: torch.Generator) -> FrameSample:
        """A random (source by weight, frame, `views` distinct training cameras) sample."""
        s = self.sources[int(torch.multinomial(self.weights, 1, generator=generator))]
        frame = s.frames[int(torch.randint(len(s.frames), (1,), generator=generator))]
        train = self.splits[s.name][0]
        picks = torch.randperm(len(train), generator=generator)[: self.views].tolist()
        return self.load(s, frame, [train[i] for i in picks])

    def load(self, source: GGDSource, frame: int, cameras: list[str]) -> FrameSample:
        vertices, transforms = source.posed(frame)
        return FrameSample(source.name, frame, source.decoder_input(frame, self.resolution, self.kind),
                           vertices, transforms, source.views(frame, cameras, scale=self.image_scale))

    def validation(self) -> list[FrameSample]:
        """Held-out cameras on every `val_frame_step`-th frame of each source."""
        out = []
        for s in self.sources:
            val = self.splits[s.name][1]
            if val:
                out += [self.load(s, f, val) for f in s.frames[:: self.val_frame_step]]
        return out
