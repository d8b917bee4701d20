"""COLMAP models read as they are: a folder with ``images/`` and the model COLMAP wrote for them
in ``sparse/0`` (or ``sparse``), binary (``cameras.bin``, ``images.bin``) or text (``*.txt``),
read into a ``split.Split`` with nerfstudio's COLMAP conventions.

- Each registered image is a frame, ``images/<its name>``; images the model does not register
  are left out, and how many that is is said once (``progress.note``); a model that registers
  fewer than ``MIN_FRAMES`` images (too few to train on and hold views out) is refused.
  Poses: COLMAP's world-to-camera (R, t) with the camera looking along +z, y
  down, becomes the OpenGL camera-to-world of a transforms.json, inv([R | t]) with its y and z
  axes negated; the world stays COLMAP's (the field's frame is then found from the cameras,
  as for any capture without Instant-NGP's box: ``capture.capture_frame``).
- Camera models, with their parameters as COLMAP orders them: ``SIMPLE_PINHOLE`` (f, cx, cy)
  and ``PINHOLE`` (fx, fy, cx, cy) as pinholes; ``SIMPLE_RADIAL`` (f, cx, cy, k),
  ``RADIAL`` (f, cx, cy, k1, k2) and ``OPENCV`` (fx, fy, cx, cy, k1, k2, p1, p2) as OpenCV
  distortion. Others (fisheyes, ``FULL_OPENCV``, ...) are refused by name. COLMAP's principal
  point counts from the top-left corner of the image, as a transforms.json's ``cx``, ``cy``.
- Splits as a capture without file lists: every 8th image by name is held out.

The model converts to the capture's own description (``transforms``: the dict a
transforms.json would hold, per-frame intrinsics), which ``capture.from_meta`` reads, so a
model and the transforms.json of the same cameras read to the same rays. Reading uses
``pycolmap``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import capture
from ..progress import note
from .split import Split
from ..errors import InputError, MissingFileError

# COLMAP's camera models this reader takes: name -> the transforms.json keys of its parameters.
CAMERA_MODELS = {
    "SIMPLE_PINHOLE": ("f", "cx", "cy"),
    "PINHOLE": ("fl_x", "fl_y", "cx", "cy"),
    "SIMPLE_RADIAL": ("f", "cx", "cy", "k1"),
    "RADIAL": ("f", "cx", "cy", "k1", "k2"),
    "OPENCV": ("fl_x", "fl_y", "cx", "cy", "k1", "k2", "p1", "p2"),
}
MODEL_FILES = ("cameras.bin", "cameras.txt")
MIN_FRAMES = 3


def find(path) -> Path | None:
    """The model folder of the COLMAP capture at ``path`` (``sparse/0`` or ``sparse``, beside
    ``images/``), or None."""
    path = Path(path)
    if not (path / "images").is_dir():
        return None
    for model in (path / "sparse" / "0", path / "sparse"):
        if any((model / f).is_file() for f in MODEL_FILES):
            return model
    return None


def load_split(path, split: str = "train", background=(1.0, 1.0, 1.0), res: int | None = None,
               limit: int | None = None) -> Split:
    """Read ``split`` of the COLMAP capture at ``path`` (``capture.load_split``'s arguments)."""
    path = Path(path)
    model = find(path)
    if model is None:
        raise MissingFileError(f"{path} holds no COLMAP model (images/ and sparse/0/cameras.bin or .txt)")
    # As if a transforms.json beside images/: image paths are relative to it, and refined
    # poses are written back under that name.
    return capture.from_meta(transforms(path, model), path / capture.FILE, split, background, res, limit)


def transforms(path: Path, model: Path) -> dict:
    """The transforms.json (nerfstudio's layout, per-frame intrinsics) of the model in folder
    ``model`` for the images in ``path``/images."""
    import pycolmap  # (only captures from COLMAP need it)
    try:
        reconstruction = pycolmap.Reconstruction(str(model))
    except Exception as err:
        raise InputError(f"{model}: not a readable COLMAP model ({err})") from None
    frames = []
    for image in sorted(reconstruction.images.values(), key=lambda im: im.name):
        if not image.has_pose:
            continue
        file = path / "images" / image.name
        if not file.is_file():
            raise MissingFileError(f"{model}: image {image.name!r} is in the model but not in {path / 'images'}")
        frames.append({"file_path": f"images/{image.name}", "transform_matrix": _camera_to_world(image).tolist(),
                       **_intrinsics(reconstruction.cameras[image.camera_id], model)})
    folder = sum(1 for p in (path / "images").iterdir() if p.suffix.lower() in capture.EXTENSIONS)
    if len(frames) < MIN_FRAMES:
        raise InputError(f"{model}: the model registers {len(frames)} of the {folder} images in {path / 'images'}; "
                         f"at least {MIN_FRAMES} are needed to train and hold views out")
    if len(frames) < folder:
        note(f"{model}: the model registers {len(frames)} of the {folder} images in {path / 'images'}; "
             "the others are left out")
    return {"frames": frames}


def _camera_to_world(image) -> np.ndarray:
    """The OpenGL camera-to-world 4x4 of a COLMAP image's world-to-camera pose."""
    w2c = np.eye(4)
    w2c[:3] = np.asarray(image.cam_from_world().matrix(), np.float64)
    c2w = np.linalg.inv(w2c)
    c2w[:3, 1:3] *= -1.0  # camera y down, z forward -> y up, z backward
    return c2w


def _intrinsics(camera, model: Path) -> dict:
    """A COLMAP camera as a transforms.json frame's intrinsics keys."""
    name = camera.model.name
    if name not in CAMERA_MODELS:
        raise InputError(f"{model}: camera {camera.camera_id} has the camera model {name}, which is not supported "
                         f"(supported: {', '.join(CAMERA_MODELS)})")
    values = dict(zip(CAMERA_MODELS[name], (float(v) for v in camera.params)))
    if "f" in values:
        values["fl_x"] = values["fl_y"] = values.pop("f")
    distorted = any(k in values for k in capture.COEFFICIENTS)
    return {"camera_model": "OPENCV" if distorted else "PINHOLE", "w": int(camera.width), "h": int(camera.height),
            **values}
