"""Novel views along a camera path: a run, or a scene with the nerf integrator, rendered frame
by frame into a video or a folder of images.

``render_path(source, path, out)`` renders every frame of a ``data.camerapath.CameraPath``
through one Mitsuba ``perspective`` sensor moved from frame to frame (its pose and field of
view): for a run (its folder or checkpoint) through the ``nerf`` integrator as the checkpoint
was trained (``evaluate.nerf_scene``: the same images as ``mi-nerf eval`` for the same
cameras), for a scene file through that scene, whose own sensor it replaces (at that
sensor's samples per pixel, or ``spp``). ``out`` is

    OUT.mp4        H.264 at the path's frame rate (PyAV), sRGB
    OUT.gif        an animated GIF at the path's frame rate, sRGB
    OUT/           a new folder of frame_00000.png (sRGB with alpha), or .exr (linear) with ``exr``

each written under a temporary name and renamed when complete: nothing is half-written, and
an existing folder that holds anything is refused.
"""
from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import mitsuba as mi
import numpy as np

from ..data import cameras, images
from ..errors import ExistsError, InputError, MissingFileError, scene_message
from ..progress import bar as progress_bar
from ..train import rundir
from .evaluate import nerf_scene

VIDEO_SUFFIXES = (".mp4", ".gif")


def output_kind(out) -> str:
    """"mp4", "gif" or "folder" for an output path; anything else is refused by name."""
    suffix = Path(out).suffix.lower()
    if suffix in VIDEO_SUFFIXES:
        return suffix[1:]
    if suffix == "":
        return "folder"
    raise InputError(f"output {out} must be a video (.mp4, .gif) or a folder (a path without an extension)")


def path_scene(source, camera_path, spp: int | None = None, aovs: str = "") -> tuple:
    """(scene, sensor, samples per pixel) that render ``camera_path``'s frames of ``source``:
    a run folder, a checkpoint (.npz) or a scene file (.xml) with the nerf integrator (its
    own integrator's AOVs; a run's: ``aovs``)."""
    source = Path(source)
    c2w, w, h, angle = camera_path.poses[0], camera_path.width, camera_path.height, camera_path.camera_angle_x(0)
    if source.suffix.lower() == ".xml":
        if not source.is_file():
            raise MissingFileError(f"scene file {source} does not exist")
        try:
            scene = mi.load_file(str(source))
        except Exception as e:
            raise InputError(f"Mitsuba cannot load {source}: {scene_message(e)}") from None
        own = scene.sensors()[0].sampler().sample_count() if scene.sensors() else 1
        sensor = mi.load_dict(cameras.perspective_sensor_dict(c2w, w, h, angle, spp=spp or own))
        return scene, sensor, spp or own
    ckpt = source if source.suffix == ".npz" else rundir.checkpoint_path(source)
    if not ckpt.is_file():
        raise MissingFileError(f"{source} is neither a run folder with {rundir.checkpoint_path(Path('')).name}, "
                               "a checkpoint (.npz) nor a scene file (.xml)")
    scene = nerf_scene(ckpt, c2w, w, h, angle, aovs=aovs)
    return scene, scene.sensors()[0], spp or 1


def render_frames(scene, sensor, camera_path, spp: int = 1, progress: bool = True, desc: str = "rendering path"):
    """Yield (index, linear RGBA float32 (H, W, 4), seconds) for each frame of ``camera_path``."""
    params = mi.traverse(sensor)
    for i in progress_bar(range(len(camera_path)), desc=desc, unit="frame", disable=not progress):
        params["to_world"] = cameras.mitsuba_to_world(camera_path.poses[i])
        params["x_fov"] = math.degrees(camera_path.camera_angle_x(i))
        params.update()
        t0 = time.perf_counter()
        img = np.array(mi.render(scene, sensor=sensor, spp=spp), dtype=np.float32)
        seconds = time.perf_counter() - t0
        alpha = img[..., 3:4] if img.shape[-1] >= 4 else np.ones_like(img[..., :1])
        yield i, np.concatenate([img[..., :3], alpha], -1), seconds


def to_uint8(linear_rgb) -> np.ndarray:
    """sRGB bytes (H, W, 3) of linear radiance."""
    return np.round(np.clip(images.linear_to_srgb(np.clip(linear_rgb, 0, None)), 0, 1) * 255).astype(np.uint8)


def write_mp4(path, frames, fps: float) -> None:
    """An H.264 MP4 (yuv420p, so odd sizes are padded by one edge row or column) of sRGB
    ``frames`` (uint8 (H, W, 3)) at ``fps``, atomically."""
    import av
    frames = [np.pad(f, ((0, f.shape[0] % 2), (0, f.shape[1] % 2), (0, 0)), mode="edge") for f in frames]
    with images.atomic_path(path) as tmp:
        with av.open(str(tmp), "w", format="mp4") as container:
            stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
            stream.height, stream.width = frames[0].shape[:2]
            stream.pix_fmt = "yuv420p"
            stream.options = {"crf": "18"}
            for f in frames:
                container.mux(stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
            container.mux(stream.encode())


def write_gif(path, frames, fps: float) -> None:
    """An animated GIF of sRGB ``frames`` at ``fps``, looping, atomically."""
    import imageio.v3 as iio
    with images.atomic_path(path) as tmp:
        iio.imwrite(tmp, np.stack(frames), extension=".gif", duration=1000.0 / fps, loop=0)


def render_path(source, camera_path, out, res: int | None = None, spp: int | None = None, exr: bool = False,
                progress: bool = True) -> dict:
    """Render ``camera_path`` (at width ``res``, the height following) of ``source`` into
    ``out`` (the module's outputs); returns {frames, fps, width, height, seconds_per_frame}."""
    kind, out = output_kind(out), Path(out)
    if kind == "folder" and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExistsError(f"output folder {out} already exists and is not empty; choose another")
    camera_path = camera_path.resized(res)
    scene, sensor, spp = path_scene(source, camera_path, spp)
    rendered = render_frames(scene, sensor, camera_path, spp, progress)
    if kind == "folder":
        seconds = _write_folder(out, rendered, exr)
    else:
        frames, seconds = [], []
        for _, img, s in rendered:
            frames.append(to_uint8(img[..., :3]))
            seconds.append(s)
        (write_mp4 if kind == "mp4" else write_gif)(out, frames, camera_path.fps)
    return {"frames": len(camera_path), "fps": camera_path.fps, "width": camera_path.width,
            "height": camera_path.height, "seconds_per_frame": float(np.median(seconds))}


def _write_folder(out: Path, rendered, exr: bool) -> list:
    """Write the frames into a temporary folder beside ``out``, renamed to it when complete."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    seconds = []
    try:
        for i, img, s in rendered:
            if exr:
                images.write_exr(tmp / f"frame_{i:05d}.exr", img)
            else:
                images.write_png(tmp / f"frame_{i:05d}.png",
                                 np.concatenate([images.linear_to_srgb(img[..., :3]), img[..., 3:]], -1))
            seconds.append(s)
        os.chmod(tmp, 0o777 & ~_umask())
        if out.exists():
            out.rmdir()  # empty (checked above)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return seconds


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
