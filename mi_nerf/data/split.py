"""A split of posed images in memory (``Split``), and what every reader of a format shares:
reading JSON, checking poses, finding, compositing and downscaling images, and writing
refined poses back in the file's own layout.

Images are composited over ``background`` in sRGB, as NeRF-synthetic is evaluated: PNG and
JPEG colours are straight-alpha sRGB; EXR colours linear and premultiplied, converted to
the same. Every malformed input raises an error that names the file (and frame) at fault.
"""
from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numpy as np

from . import cameras, images
from .frame import BOX, FAR, NEAR, Frame
from ..errors import InputError, MissingFileError


@dataclass
class Split:
    """One split of a dataset, in memory."""
    images: np.ndarray        # (N, H, W, 3) float32, sRGB in [0, 1], over the background
    alpha: np.ndarray         # (N, H, W) float32 in [0, 1]
    poses: np.ndarray         # (N, 4, 4) float64 camera-to-world (OpenGL), the data's coordinates
    camera_angle_x: float | None = None  # radians (NeRF-synthetic; or from ``intrinsics``)
    files: list = None        # the image path of each view
    background: tuple = (1.0, 1.0, 1.0)
    frame: Frame = Frame.identity()  # world -> field
    near: float = NEAR        # the sampling range along rays, field units
    far: float = FAR
    intrinsics: np.ndarray | None = None  # (N, 9) ``cameras.INTRINSICS`` per view (None:
                                          # the pinhole of ``camera_angle_x``)
    bound: float = BOX        # the box [-bound, bound]^3 the field models, field units
    contract: float = 0.0     # where the scene reaches the horizon: the inner half-size of a
                              # scene contraction (``fields.contraction``) to train with; 0: none
    object_box: float | None = BOX  # half size of the box that holds the object (the dataset's
                              # aabb, Instant-NGP's unit cube), field units; None: not known
    capture: bool = False     # photos (a capture), not renders
    source: Path | None = None  # the transforms file the views were read from
    source_frames: list = None  # each view's index in that file's ``frames``
    applied: np.ndarray = dc_field(default_factory=lambda: np.eye(4))  # the data's coordinates ->
                              # the file's (nerfstudio's ``applied_transform``)
    meta: dict | None = None  # a capture's transforms, as read (or converted from a COLMAP model)

    def __post_init__(self):
        if self.intrinsics is None:
            self.intrinsics = cameras.pinhole(self.width, self.height, self.camera_angle_x, len(self.images))
        if self.camera_angle_x is None:
            self.camera_angle_x = 2.0 * float(np.arctan(0.5 * self.width / self.intrinsics[0, 0]))

    @property
    def distorted(self) -> bool:
        """Whether any view has a nonzero distortion coefficient."""
        return bool(np.any(self.intrinsics[:, 4:] != 0.0))

    @property
    def is_pinhole(self) -> bool:
        """Whether every view is the NeRF-synthetic camera of ``camera_angle_x`` (Mitsuba's
        ``perspective`` sensor renders it)."""
        return bool(np.allclose(self.intrinsics, cameras.pinhole(self.width, self.height, self.camera_angle_x,
                                                                len(self)), rtol=1e-6, atol=1e-6))

    @property
    def sensor_intrinsics(self) -> np.ndarray | None:
        """(N, 9) the views' intrinsics where they need the ``opencv`` sensor (a real camera),
        None where Mitsuba's ``perspective`` renders them (``is_pinhole``)."""
        return None if self.is_pinhole else self.intrinsics

    @property
    def field_poses(self) -> np.ndarray:
        """(N, 4, 4) the poses in the field's frame (what training sees)."""
        return self.frame.poses_to_field(self.poses)

    @property
    def height(self) -> int:
        return self.images.shape[1]

    @property
    def width(self) -> int:
        return self.images.shape[2]

    @property
    def focal(self) -> float:
        """The views' median horizontal focal length, pixels."""
        return float(np.median(self.intrinsics[:, 0]))

    def __len__(self) -> int:
        return len(self.images)


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist")
    try:
        meta = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(meta, dict):
        raise InputError(f"{path}: expected a JSON object at the top level")
    return meta


def check_pose(c2w: np.ndarray, transforms: Path, k: int, tol: float = 1e-3) -> None:
    """A camera-to-world pose: finite, bottom row 0 0 0 1, a rotation (R^T R = I, det +1)."""
    where = f"{transforms}: frame {k} transform_matrix"
    if not np.all(np.isfinite(c2w)):
        raise InputError(f"{where} has NaN or Inf entries")
    if not np.allclose(c2w[3], [0.0, 0.0, 0.0, 1.0], atol=tol):
        raise InputError(f"{where} has bottom row {c2w[3].tolist()}, expected [0, 0, 0, 1]")
    r = c2w[:3, :3]
    if not np.allclose(r.T @ r, np.eye(3), atol=tol) or not abs(np.linalg.det(r) - 1.0) < tol:
        raise InputError(f"{where}: its 3x3 block is not a rotation (orthonormal with determinant +1; "
                         f"determinant {np.linalg.det(r):.4g})")


def with_extension(base: Path, extensions) -> Path | None:
    """``base`` with the first of ``extensions`` that names a file, or None."""
    for ext in extensions:
        p = base.with_name(base.name + ext)
        if p.is_file():
            return p
    return None


def over_background(rgba: np.ndarray, path: Path, background) -> tuple:
    """(rgb sRGB over background (H, W, 3), alpha (H, W)) from a file's pixels."""
    if not np.all(np.isfinite(rgba)):
        raise InputError(f"image {path} has NaN or Inf pixels")
    alpha = np.clip(rgba[..., 3], 0.0, 1.0) if rgba.shape[-1] == 4 else np.ones(rgba.shape[:2], np.float32)
    if path.suffix.lower() == ".exr":
        rgb = images.linear_to_srgb(images.unpremultiply(rgba[..., :3], alpha[..., None]))
    else:
        rgb = rgba[..., :3]
    rgb = np.clip(rgb, 0.0, 1.0)
    bg = np.asarray(background, np.float32)
    return (rgb * alpha[..., None] + bg * (1.0 - alpha[..., None])).astype(np.float32), alpha


def downscale(rgba: np.ndarray, width: int, path: Path) -> np.ndarray:
    """Box-filter an image down to ``width`` (premultiplied, so edges stay right)."""
    h, w = rgba.shape[:2]
    if width == w:
        return rgba
    if width > w or w % width or h % (w // width):
        raise InputError(f"image {path} is {w}x{h}; --res {width} must divide its width "
                         f"(and height) by a whole factor")
    f = w // width
    premul = rgba.copy()
    if rgba.shape[-1] == 4:
        premul[..., :3] *= rgba[..., 3:4]
    small = premul.reshape(h // f, f, w // f, f, -1).mean(axis=(1, 3))
    if rgba.shape[-1] == 4:
        small[..., :3] = images.unpremultiply(small[..., :3], small[..., 3:4])
    return small


def read_view(path: Path, background, res: int | None = None, like=None) -> tuple:
    """(rgb over ``background`` (H, W, 3), alpha (H, W), the file's own (width, height)) of the image at
    ``path``, box-filtered down to width ``res`` where given (``downscale``); ``like``: (the
    rgb of an earlier view of the split, its path), whose size this view must match."""
    rgba = images.read_image(path)
    size = rgba.shape[1], rgba.shape[0]
    if res:
        rgba = downscale(rgba, res, path)
    if like is not None and rgba.shape[:2] != like[0].shape[:2]:
        raise InputError(f"image {path} is {rgba.shape[1]}x{rgba.shape[0]}, but {like[1]} is "
                         f"{like[0].shape[1]}x{like[0].shape[0]}: all images of a split must match")
    rgb, alpha = over_background(rgba, path, background)
    return rgb, alpha, size


def write_poses(split: Split, poses, path) -> None:
    """Write ``split``'s transforms file with its views' poses replaced by ``poses`` (N, 4, 4,
    the data's coordinates) to ``path``, atomically, in the file's own layout and coordinates
    (refined poses: ``train``); image paths become absolute, so that the file reads from
    anywhere."""
    meta = copy.deepcopy(split.meta) if split.meta is not None else read_json(split.source)
    frames = meta["frames"]
    for k, c2w in zip(split.source_frames, np.asarray(poses, np.float64)):
        frames[k]["transform_matrix"] = (split.applied @ c2w).tolist()
    def absolute(file_path: str) -> str:
        return str((split.source.parent / file_path).resolve())
    for frame in frames:
        frame["file_path"] = absolute(frame["file_path"])
    for key in ("train_filenames", "val_filenames", "test_filenames"):   # (nerfstudio's lists)
        if isinstance(meta.get(key), list):
            meta[key] = [absolute(n) if isinstance(n, str) else n for n in meta[key]]
    images.atomic_write_text(path, json.dumps(meta, indent=2))
