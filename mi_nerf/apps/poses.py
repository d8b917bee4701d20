"""``mi-nerf poses PHOTOS OUT``: photos without poses (a folder of images, or a video sampled to
``frames`` frames) to a capture that ``train``, ``eval`` and ``demo --data`` read.

OUT holds ``images/`` (the photos, copied; a video's frames as JPEGs), COLMAP's model of them in
``sparse/0`` (binary) with its ``database.db``, and ``transforms.json`` (nerfstudio's layout,
``colmap.transforms``: what the model reads to). Structure from motion is ``data.sfm``'s: SIFT,
matching (exhaustive for photos, sequential for a video's frames in order), incremental mapping.
Everything is written into a hidden folder beside OUT and renamed to OUT at the end: a failed
run leaves nothing, and an OUT that exists and is not empty is refused.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from .. import progress
from .. import data
from ..data import capture, colmap, images, sfm
from ..errors import InputError, MissingFileError

IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")
VIDEO_EXTENSIONS = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm")
MIN_IMAGES = 3


def are_photos(path) -> bool:
    """Whether ``path`` is a video file or a folder holding images (and no poses): what
    ``run_poses`` takes."""
    path = Path(path)
    if path.is_file():
        return path.suffix.lower() in VIDEO_EXTENSIONS
    return (path.is_dir() and data.format_of(path) is None
            and any(p.suffix.lower() in IMAGE_EXTENSIONS for p in path.iterdir()))


def run_poses(photos, out, camera_model: str = "OPENCV", matcher: str = "auto", max_size: int = 1000,
              frames: int = 100, show_progress: bool = True) -> dict:
    """Recover the poses of ``photos`` into the capture folder ``out`` (the module's layout);
    returns a summary: images, registered, points, mean reprojection error (pixels), matcher,
    seconds per stage."""
    photos, out = Path(photos), Path(out)
    if not photos.exists():
        raise MissingFileError(f"poses: {photos} does not exist")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise InputError(f"poses: {out} exists and is not empty; name a new folder (nothing is overwritten)")
    if camera_model not in colmap.CAMERA_MODELS:
        raise InputError(f"poses: camera model must be one of {', '.join(colmap.CAMERA_MODELS)}, not {camera_model!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        video = photos.is_file()
        names = _video_frames(photos, work / "images", frames) if video else _copy_images(photos, work / "images")
        summary = _reconstruct(work, names, photos, camera_model, matcher, video, max_size, show_progress)
        if out.exists():
            out.rmdir()
        os.replace(work, out)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    return summary


def _reconstruct(work: Path, names: list, photos: Path, camera_model: str, matcher: str, ordered: bool,
                 max_size: int, show_progress: bool) -> dict:
    """The three stages in ``work``, the model and transforms.json written there; the summary."""
    sfm.quiet()
    database, seconds = work / "database.db", {}
    bar = progress.bar(total=len(names), desc="poses: features", unit="image", disable=not show_progress)
    start = time.perf_counter()
    sfm.features(database, work / "images", names, camera_model, max_size)
    bar.update(len(names))
    seconds["features"], start = time.perf_counter() - start, time.perf_counter()
    bar.set_description("poses: matching")
    used = sfm.match(database, matcher, len(names), ordered)
    seconds["matching"], start = time.perf_counter() - start, time.perf_counter()
    bar.close()
    # (registrations counted as they come: a model the mapper gives up on counts too)
    bar = progress.bar(desc="poses: mapping, images registered", unit="image", disable=not show_progress)
    reconstruction = sfm.mapping(database, work / "images", work / "mapping", on_image=lambda: bar.update(1))
    seconds["mapping"] = time.perf_counter() - start
    bar.close()
    registered = 0 if reconstruction is None else reconstruction.num_reg_images()
    if registered < sfm.MIN_REGISTERED:
        raise InputError(f"poses: mapping registered {registered} of the {len(names)} images of {photos} (at least "
                         f"{sfm.MIN_REGISTERED} needed): structure from motion needs texture and overlap between "
                         f"neighbouring photos")
    model = work / "sparse" / "0"
    model.mkdir(parents=True)
    reconstruction.write(str(model))
    shutil.rmtree(work / "mapping", ignore_errors=True)
    meta = colmap.transforms(work, model)
    images.atomic_write_text(work / capture.FILE, json.dumps(meta, indent=1))
    return {"images": len(names), "registered": registered, "points": reconstruction.num_points3D(),
            "reprojection_error": float(reconstruction.compute_mean_reprojection_error()), "matcher": used,
            "seconds": seconds}


def _copy_images(folder: Path, target: Path) -> list:
    """The images of ``folder`` (sorted by name) copied into ``target``; their names."""
    if not folder.is_dir():
        raise InputError(f"poses: {folder} is neither a folder of photos nor a video "
                         f"({', '.join(VIDEO_EXTENSIONS)})")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file())
    if len(files) < MIN_IMAGES:
        raise InputError(f"poses: {folder} holds {len(files)} images ({', '.join(IMAGE_EXTENSIONS)}); "
                         f"structure from motion needs at least {MIN_IMAGES}")
    sizes = {}   # (width, height) -> the files of that size
    for f in files:
        try:
            shape = iio.imread(f).shape
        except Exception:
            shape = ()
        if len(shape) not in (2, 3):
            raise InputError(f"poses: {f} is not a readable image")
        sizes.setdefault((shape[1], shape[0]), []).append(f)
    if len(sizes) > 1:
        (size, most), (other, few) = sorted(sizes.items(), key=lambda kv: -len(kv[1]))[:2]
        raise InputError(f"poses: the photos in {folder} are of {len(sizes)} sizes ({len(most)} of {size[0]}x{size[1]}, "
                         f"{len(few)} like {few[0].name} of {other[0]}x{other[1]}); one camera needs one size: "
                         "resize or rotate them to one, or pose each size in its own folder")
    target.mkdir(parents=True)
    for f in files:
        shutil.copy2(f, target / f.name)
    return [f.name for f in files]


def _video_frames(video: Path, target: Path, count: int) -> list:
    """``count`` frames of ``video`` evenly spaced in time, as JPEGs in ``target``; their names."""
    if video.suffix.lower() not in VIDEO_EXTENSIONS:
        raise InputError(f"poses: {video} is not a video ({', '.join(VIDEO_EXTENSIONS)}) nor a folder of photos")
    if count < MIN_IMAGES:
        raise InputError(f"poses: frames must be at least {MIN_IMAGES} (got {count})")
    try:
        total = sum(1 for _ in iio.imiter(video, plugin="pyav"))
    except Exception as err:
        raise InputError(f"poses: {video} is not a readable video ({err})") from None
    if total < MIN_IMAGES:
        raise InputError(f"poses: {video} has {total} frames; structure from motion needs at least {MIN_IMAGES}")
    keep = set(np.round(np.linspace(0, total - 1, min(count, total))).astype(int).tolist())
    target.mkdir(parents=True)
    names = []
    for i, frame in enumerate(iio.imiter(video, plugin="pyav")):
        if i in keep:
            names.append(f"frame_{i:05d}.jpg")
            iio.imwrite(target / names[-1], np.asarray(frame)[..., :3], extension=".jpg", quality=95)
    return names
