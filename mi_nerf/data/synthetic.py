"""Posed images in the NeRF-synthetic ("Blender") layout, read for training and evaluation.

A split is ``transforms_<split>.json`` (``camera_angle_x`` in radians and ``frames[]`` with
``file_path`` and a 4x4 OpenGL camera-to-world ``transform_matrix``) plus its images; a
dataset in its own coordinates also records ``aabb`` ([[x, y, z], [x, y, z]], the world box
the field models), ``up`` ([x, y, z]) and ``near``/``far`` (world units), from which the
field's frame follows (``frame.Frame.from_box``; without them: the identity). A
``file_path`` without an extension means PNG (or EXR with ``prefer_exr``). Images are
composited over ``background`` in sRGB, as NeRF-synthetic is evaluated: PNG colours are
straight-alpha sRGB; EXR colours linear and premultiplied, converted to the same.
Every malformed input raises an error that names the file (and frame) at fault.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .frame import FAR, NEAR, Frame
from .split import Split, check_pose, read_json, read_view, with_extension
from ..errors import InputError, MissingFileError


def load_split(folder, split: str = "train", background=(1.0, 1.0, 1.0), res: int | None = None,
               prefer_exr: bool = False, limit: int | None = None) -> Split:
    """Read ``folder/transforms_<split>.json`` and its images.

    Args:
        background: RGB in [0, 1] that transparent pixels are composited over.
        res: optional image width to box-filter down to (a whole divisor of the width).
        limit: read only the first ``limit`` frames.
    """
    folder = Path(folder)
    transforms = folder / f"transforms_{split}.json"
    meta = read_json(transforms)
    for key in ("camera_angle_x", "frames"):
        if key not in meta:
            raise InputError(f"{transforms} has no key {key!r}")
    angle = meta["camera_angle_x"]
    if not isinstance(angle, (int, float)) or not np.isfinite(angle) or not 0 < angle < np.pi:
        raise InputError(f"{transforms}: camera_angle_x must be a number in (0, pi), got {angle!r}")
    frames = meta["frames"]
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{transforms}: 'frames' must be a non-empty list")
    frames = frames[:limit] if limit else frames

    rgbs, alphas, poses, files = [], [], [], []
    for k, frame in enumerate(frames):
        for key in ("file_path", "transform_matrix"):
            if not isinstance(frame, dict) or key not in frame:
                raise InputError(f"{transforms}: frame {k} has no key {key!r}")
        try:
            c2w = np.asarray(frame["transform_matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{transforms}: frame {k} transform_matrix is not a 4x4 matrix of numbers") from None
        if c2w.shape != (4, 4):
            raise InputError(f"{transforms}: frame {k} transform_matrix has shape {c2w.shape}, expected (4, 4)")
        check_pose(c2w, transforms, k)
        if not isinstance(frame["file_path"], str) or not frame["file_path"]:
            raise InputError(f"{transforms}: frame {k} file_path must be a non-empty string, "
                             f"not {frame['file_path']!r}")
        path = _frame_image(folder, transforms, k, frame["file_path"], prefer_exr)
        rgb, alpha, _ = read_view(path, background, res, (rgbs[0], files[0]) if rgbs else None)
        rgbs.append(rgb)
        alphas.append(alpha)
        poses.append(c2w)
        files.append(path)
    frame, near, far = read_frame(meta, transforms)
    return Split(images=np.stack(rgbs), alpha=np.stack(alphas), poses=np.stack(poses),
                 camera_angle_x=float(angle), files=files, background=tuple(background),
                 frame=frame, near=near, far=far, source=transforms, source_frames=list(range(len(frames))))


def _frame_image(folder: Path, transforms: Path, k: int, file_path: str, prefer_exr: bool) -> Path:
    base = folder / file_path
    if base.suffix.lower() in (".png", ".exr", ".jpg", ".jpeg"):
        return base
    found = with_extension(base, (".exr", ".png") if prefer_exr else (".png", ".exr"))
    if found is not None:
        return found
    raise MissingFileError(f"{transforms}: frame {k} names {file_path!r}, but neither "
                            f"{base.name}.png nor {base.name}.exr exists in {base.parent}")


def read_frame(meta: dict, source) -> tuple:
    """(Frame, near, far in field units) from a transforms file's ``aabb``, ``up``, ``near``,
    ``far`` (each optional; errors name ``source`` and the key)."""
    def vector(key, shape):
        try:
            v = np.asarray(meta[key], np.float64)
        except (TypeError, ValueError):
            v = np.zeros(0)
        if v.shape != shape or not np.all(np.isfinite(v)):
            raise InputError(f"{source}: {key} must be {'[[x, y, z], [x, y, z]]' if shape == (2, 3) else '[x, y, z]'} "
                             f"of finite numbers, not {meta[key]!r}")
        return v
    frame = Frame.identity()
    if "aabb" in meta:
        box = vector("aabb", (2, 3))
        if not np.all(box[1] > box[0]):
            raise InputError(f"{source}: aabb's second corner must exceed its first on every axis, got {box.tolist()}")
        up = vector("up", (3,)) if "up" in meta else np.array([0.0, 0.0, 1.0])
        if np.linalg.norm(up) < 1e-9:
            raise InputError(f"{source}: up must not be zero")
        frame = Frame.from_box(box[0], box[1], up)
    elif "up" in meta:
        raise InputError(f"{source}: up without aabb (the frame needs the box)")
    near, far = (meta.get(k, v / frame.scale) for k, v in (("near", NEAR), ("far", FAR)))
    for key, v in (("near", near), ("far", far)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise InputError(f"{source}: {key} must be a number, not {v!r}")
    if not 0 <= near < far:
        raise InputError(f"{source}: need 0 <= near < far (got near={near}, far={far})")
    return frame, frame.scale * float(near), frame.scale * float(far)
