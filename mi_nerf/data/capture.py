"""Captures: Instant-NGP's and nerfstudio's ``transforms.json``, read into a ``split.Split``.

One file holds every frame of a capture (from a phone, COLMAP's ``colmap2nerf.py`` or
``ns-process-data``):

- intrinsics globally or per frame (a frame's own value wins): ``fl_x``, ``fl_y`` (pixels;
  or ``camera_angle_x``, ``camera_angle_y`` in radians; ``fl_y`` defaults to ``fl_x``),
  ``cx``, ``cy`` (pixels from the top-left corner; default the centre), ``w``, ``h`` (checked
  against the image), ``camera_model`` ``PINHOLE``, ``SIMPLE_PINHOLE`` or ``OPENCV`` (default
  ``OPENCV`` where a coefficient is given) with ``k1``, ``k2``, ``k3``, ``p1``, ``p2``;
- ``frames[]`` of ``file_path`` (relative to the file; with or without an extension: .png,
  .jpg, .jpeg, .exr are tried) and a 4x4 OpenGL camera-to-world ``transform_matrix``;
- Instant-NGP's ``scale`` and ``offset`` (its unit cube, p * scale + offset in [0, 1]^3, is
  the content's box) and ``aabb_scale`` (how far the scene reaches beyond it, recorded);
- nerfstudio's ``applied_transform`` (3x4 or 4x4: the rotation ``ns-process-data`` applied to
  COLMAP's poses; poses are returned in COLMAP's coordinates, the capture's own) and
  ``{train,val,test}_filenames``.

Splits: the ``*_filenames`` lists where the file has them (val and test stand in for each
other). Otherwise the frames, sorted by ``file_path``, are split as nerfstudio and mip-NeRF
360 evaluate: every 8th (indices 0, 8, 16, ...) is held out as ``test`` (and ``val``), the
rest is ``train``.

The field's frame (``frame.Frame``) is computed from all the frames, so that every split
shares it: up is the cameras' mean up vector; the centre is the box centre of Instant-NGP's
``scale``/``offset`` where given, else the point closest to every camera's optical axis
(where the cameras look, as ``colmap2nerf.py`` centres; the cameras' mean position when
their axes are near parallel); the scale maps Instant-NGP's unit cube onto the field's box
where given, else the cameras' mean distance from the centre onto ``frame.RADIUS``.

Everything in view must be modelled, out to the walls of the room: the field's box is
``aabb_scale`` times the object's (Instant-NGP's meaning: its unit cube, scaled about the
centre), 1.5 * aabb_scale field units; without an ``aabb_scale``, the smallest power of two
that holds the cameras and as far again beyond them. The sampling range brackets the box
from every camera: near = min(2, the nearest camera's distance - 1.5), far = max(6, the
farthest one's + the box's half diagonal), field units; training keeps the step length of
the standard range (4 / samples) by taking more steps (``TrainConfig.take_range``), and
the march leaps over the empty cells.

A capture without an ``aabb_scale`` says nothing of how far its scene reaches (COLMAP's models,
poses from photos, most phone captures): it is taken to reach the horizon, and training
contracts space beyond the box that holds the cameras (``Split.contract``: the largest
||eye||_inf, at least 1.5 field units; ``TrainConfig.contract``), as mip-NeRF 360 and nerfstudio
do. One with an ``aabb_scale`` keeps the bounded box it states.

Every malformed input raises an ``InputError`` naming the file, the frame and the key;
nothing is written.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .split import Split, check_pose, read_json, read_view, with_extension
from ..errors import InputError, MissingFileError
from .frame import BOX, FAR, NEAR, RADIUS, Frame, check_similarity, rotation_to_z

FILE = "transforms.json"
CAMERA_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "OPENCV")
HOLDOUT = 8                       # every 8th frame is held out
EXTENSIONS = (".png", ".jpg", ".jpeg", ".exr", ".JPG", ".PNG", ".JPEG")
COEFFICIENTS = ("k1", "k2", "k3", "p1", "p2")


def find(path) -> Path | None:
    """The capture file of ``path`` (a transforms.json, or a folder holding one), or None."""
    path = Path(path)
    if path.is_file() and path.suffix == ".json":
        return path
    if (path / FILE).is_file():
        return path / FILE
    return None


def load_split(path, split: str = "train", background=(1.0, 1.0, 1.0), res: int | None = None,
               limit: int | None = None) -> Split:
    """Read ``split`` of the capture at ``path`` (a folder with transforms.json, or the file).

    Args:
        background: RGB in [0, 1] that transparent pixels (PNG with alpha) are composited over.
        res: the width to downscale to (a whole divisor of the images' width; the height
            follows, and the intrinsics with them).
        limit: read only the first ``limit`` frames of the split.
    """
    source = find(path)
    if source is None:
        raise MissingFileError(f"{path} holds no {FILE} (nor transforms_<split>.json)")
    return from_meta(read_json(source), source, split, background, res, limit)


def from_meta(meta: dict, source: Path, split: str, background=(1.0, 1.0, 1.0), res: int | None = None,
              limit: int | None = None) -> Split:
    """``load_split`` of a capture's ``meta`` (the contents of a transforms.json, or what another
    format converts to) as if read from ``source``: image paths are relative to its folder, and
    errors name it."""
    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{source}: 'frames' must be a non-empty list")
    for k, f in enumerate(frames):
        for key in ("file_path", "transform_matrix"):
            if not isinstance(f, dict) or key not in f:
                raise InputError(f"{source}: frame {k} has no key {key!r}")
        if not isinstance(f["file_path"], str) or not f["file_path"]:
            raise InputError(f"{source}: frame {k} file_path must be a non-empty string, not {f['file_path']!r}")
    order = sorted(range(len(frames)), key=lambda k: frames[k]["file_path"])
    applied = applied_transform(meta, source)
    poses = np.stack([pose(frames[k], k, source) for k in range(len(frames))])
    field_frame, near, far, bound, contract = capture_frame(meta, poses, applied, source)
    chosen = split_frames(meta, frames, order, split, source)[:limit]

    rgbs, alphas, intrinsics, files = [], [], [], []
    for k in chosen:
        file = image_path(source, frames[k]["file_path"], k)
        rgb, alpha, size = read_view(file, background, res, (rgbs[0], files[0]) if rgbs else None)
        intr = frame_intrinsics(meta, frames[k], k, source, *size)
        if res:
            intr[:4] /= size[0] / res
        rgbs.append(rgb)
        alphas.append(alpha)
        intrinsics.append(intr)
        files.append(file)
    world = np.linalg.inv(applied) @ poses[chosen]   # in the capture's own coordinates
    return Split(images=np.stack(rgbs), alpha=np.stack(alphas), poses=world, files=files,
                      background=tuple(background), frame=field_frame, near=near, far=far,
                      intrinsics=np.stack(intrinsics), bound=bound, contract=contract,
                      object_box=BOX if "scale" in meta or "offset" in meta else None, capture=True, source=source,
                      source_frames=list(chosen), applied=applied, meta=meta)


def pose(frame: dict, k: int, source) -> np.ndarray:
    try:
        c2w = np.asarray(frame["transform_matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: frame {k} transform_matrix is not a 4x4 matrix of numbers") from None
    if c2w.shape == (3, 4):
        c2w = np.vstack([c2w, [0.0, 0.0, 0.0, 1.0]])
    if c2w.shape != (4, 4):
        raise InputError(f"{source}: frame {k} transform_matrix has shape {c2w.shape}, expected (4, 4)")
    check_pose(c2w, source, k)
    return c2w


def applied_transform(meta: dict, source) -> np.ndarray:
    """nerfstudio's ``applied_transform`` as a 4x4 rotation (the identity without one)."""
    if "applied_transform" not in meta:
        return np.eye(4)
    try:
        a = np.asarray(meta["applied_transform"], np.float64)
    except (TypeError, ValueError):
        a = np.zeros(0)
    if a.shape == (3, 4):
        a = np.vstack([a, [0.0, 0.0, 0.0, 1.0]])
    if a.shape != (4, 4):
        raise InputError(f"{source}: applied_transform must be a 3x4 or 4x4 matrix of numbers")
    check_similarity(a, f"{source}: applied_transform")
    return a


def image_path(source: Path, file_path: str, k: int) -> Path:
    base = source.parent / file_path
    if base.suffix and base.is_file():
        return base
    found = with_extension(base, EXTENSIONS)
    if found is not None:
        return found
    raise MissingFileError(f"{source}: frame {k} file_path {file_path!r}: no such image "
                           f"({base}{'' if base.suffix else ' with .png, .jpg, .jpeg or .exr'})")


def _json_number(value, source, k, key, positive=False) -> float:
    """``value`` as a float; errors name the file, frame ``k`` (None: a global key) and key."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or (positive and not value > 0):
        rule = "a positive number" if positive else "a finite number"
        where = f"{source}:" if k is None else f"{source}: frame {k}"
        raise InputError(f"{where} {key} must be {rule}, not {value!r}")
    return float(value)


def _focal(get, key: str, angle_key: str, size: int, source, k) -> float | None:
    """A focal length in pixels from ``key`` or from the field of view ``angle_key`` across
    ``size`` pixels; None where neither is given."""
    if get(key) is not None:
        return _json_number(get(key), source, k, key, positive=True)
    if get(angle_key) is None:
        return None
    angle = _json_number(get(angle_key), source, k, angle_key, positive=True)
    if not angle < math.pi:
        raise InputError(f"{source}: frame {k} {angle_key} must be below pi, not {angle!r}")
    return 0.5 * size / math.tan(0.5 * angle)


def frame_intrinsics(meta: dict, frame: dict, k: int, source, width: int, height: int) -> np.ndarray:
    """The ``cameras.INTRINSICS`` row (9,) of frame ``k`` whose image is ``width`` x ``height``."""
    def get(key, default=None):
        return frame.get(key, meta.get(key, default))

    for key, size in (("w", width), ("h", height)):
        if get(key) is not None and _json_number(get(key), source, k, key, positive=True) != size:
            raise InputError(f"{source}: frame {k} {key} = {get(key)!r}, but its image is {width}x{height}")
    if get("is_fisheye"):
        raise InputError(f"{source}: frame {k} is_fisheye: fisheye cameras are not supported "
                         f"(camera models: {', '.join(CAMERA_MODELS)})")
    coefficients = [_json_number(get(c, 0.0), source, k, c) for c in COEFFICIENTS]
    if get("k4", 0.0) != 0.0:
        raise InputError(f"{source}: frame {k} k4: fisheye (OPENCV_FISHEYE) coefficients are not supported")
    model = get("camera_model", "OPENCV" if any(coefficients) else "PINHOLE")
    if model not in CAMERA_MODELS:
        raise InputError(f"{source}: frame {k} camera_model {model!r} is not supported "
                         f"(supported: {', '.join(CAMERA_MODELS)})")
    if model != "OPENCV" and any(coefficients):
        raise InputError(f"{source}: frame {k} camera_model {model} has no distortion, but "
                         f"{', '.join(c for c, v in zip(COEFFICIENTS, coefficients) if v)} is given")
    fx = _focal(get, "fl_x", "camera_angle_x", width, source, k)
    if fx is None:
        raise InputError(f"{source}: frame {k} has no focal length (fl_x or camera_angle_x)")
    fy = _focal(get, "fl_y", "camera_angle_y", height, source, k) or fx
    cx = _json_number(get("cx", 0.5 * width), source, k, "cx")
    cy = _json_number(get("cy", 0.5 * height), source, k, "cy")
    return np.array([fx, fy, cx, cy, *coefficients], np.float64)


def split_frames(meta: dict, frames: list, order: list, split: str, source) -> list:
    """Indices of ``split``'s frames, in file order."""
    lists = [key for key in ("train_filenames", "val_filenames", "test_filenames") if key in meta]
    if lists:
        key = f"{split}_filenames"
        if key not in meta and split in ("val", "test"):
            key = "test_filenames" if split == "val" else "val_filenames"
        if key not in meta:
            raise InputError(f"{source} has {', '.join(lists)} but no {split}_filenames")
        names = meta[key]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise InputError(f"{source}: {key} must be a list of file paths")
        where = {_normal(frames[k]["file_path"]): k for k in order}
        missing = [n for n in names if _normal(n) not in where]
        if missing:
            raise InputError(f"{source}: {key} names {missing[0]!r}, which is no frame's file_path")
        chosen = sorted((where[_normal(n)] for n in names), key=order.index)
    else:
        held = {k for i, k in enumerate(order) if i % HOLDOUT == 0}
        chosen = [k for k in order if (k in held) == (split != "train")]
    if not chosen:
        raise InputError(f"{source}: the {split} split has no frames ({len(frames)} in all"
                         f"{'' if lists else f'; every {HOLDOUT}th is held out'})")
    return chosen


def _normal(file_path: str) -> str:
    """A file path compared without './' and without its extension."""
    p = Path(file_path)
    return str(p.with_suffix("")) if p.suffix.lower() in [e.lower() for e in EXTENSIONS] else str(p)


def capture_frame(meta: dict, poses: np.ndarray, applied: np.ndarray, source) -> tuple:
    """(Frame from the capture's own coordinates to the field's, near, far, bound, contract in
    field units) of all the frames' ``poses`` (N, 4, 4) in the file's coordinates (the module's
    rule)."""
    up = poses[:, :3, 1].mean(0)
    if np.linalg.norm(up) < 1e-6:
        up = np.array([0.0, 0.0, 1.0])
    if "scale" in meta or "offset" in meta:
        scale = _json_number(meta.get("scale", 0.33), source, None, "scale", positive=True)
        offset = np.asarray(meta.get("offset", [0.5, 0.5, 0.5]), np.float64)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise InputError(f"{source}: offset must be [x, y, z] of finite numbers")
        centre, s = (0.5 - offset) / scale, BOX / (0.5 / scale)
    else:
        centre = look_at_point(poses)
        s = RADIUS / max(float(np.mean(np.linalg.norm(poses[:, :3, 3] - centre, axis=1))), 1e-9)
    in_file = Frame(rotation_to_z(up), centre, s)
    world_to_field = Frame.from_matrix(in_file.matrix @ applied)
    eyes = in_file.poses_to_field(poses)[:, :3, 3]
    contract, reach = 0.0, float(np.abs(eyes).max())  # the cameras' box
    if "aabb_scale" in meta:
        aabb_scale = _json_number(meta["aabb_scale"], source, None, "aabb_scale", positive=True)
    else:  # the cameras, and as far again beyond them: the room they stand in
        aabb_scale = 2.0 ** math.ceil(math.log2(max(2.0 * reach / BOX, 1.0)))
        contract = max(BOX, reach)
    bound = BOX * aabb_scale
    distance = np.linalg.norm(eyes, axis=1)
    near = max(0.05 * RADIUS, min(NEAR, float(distance.min()) - BOX))
    # Far enough for the box's farthest corner (for the object's box alone: its sphere).
    far = max(FAR, float(distance.max()) + (math.sqrt(3.0) * bound if aabb_scale > 1 else BOX))
    return world_to_field, near, far, bound, contract


def look_at_point(poses: np.ndarray) -> np.ndarray:
    """The point closest (least squares) to every camera's optical axis; the cameras' mean
    position when the axes are near parallel (a forward-facing capture)."""
    o, d = poses[:, :3, 3], -poses[:, :3, 2]
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    projectors = np.eye(3)[None] - d[:, :, None] * d[:, None, :]     # onto each axis' normal plane
    a, b = projectors.sum(0), np.einsum("nij,nj->i", projectors, o)
    if np.linalg.eigvalsh(a).min() < 1e-2 * len(poses):
        return o.mean(0)
    return np.linalg.solve(a, b)
