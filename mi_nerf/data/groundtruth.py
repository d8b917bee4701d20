"""Ground-truth datasets rendered by Mitsuba's path tracer, in the NeRF-synthetic layout.

``render_dataset`` writes, into one folder::

    transforms_{train,val,test}.json   camera_angle_x and frames[] of file_path + transform_matrix
    {train,val,test}/r_<i>.png         RGBA, sRGB colour with straight (non-premultiplied) alpha
    {train,val,test}/r_<i>.exr         optional: linear RGBA, premultiplied (the EXR convention)
    dataset.json                       the parameters it was made with
    light.xml (+ the files it names)   the scene's emitters: the light the views were taken under

Train and val cameras lie at random on the upper hemisphere, test cameras on an orbit at
30 degrees elevation, all at ``radius`` from the centre looking at it, in the field's frame
(``frame``): a scene is framed by its own bounding box (its shapes', emitters excluded) and
up axis (its sensor's up, snapped to the nearest axis; ``up`` overrides; +Z without a
sensor). ``framing``: ``standard`` keeps the scene's own coordinates as the field's (the box
[-1.5, 1.5]^3, radius 4, near 2, far 6, about the origin), ``fit`` scales and moves the
frame so that every view sees the whole bounding box (``frame.fit_box``), ``auto`` (the
default) is standard for a scene inside [-1.5, 1.5]^3 whose box holds the origin (this
project's scenes) and fit otherwise. Poses are written in the scene's coordinates, with
the frame's box (``aabb``), ``up``, ``near`` and ``far`` (world units). Views are rendered
one at a time through one sensor whose pose is updated, so that Mitsuba compiles its
kernel once. A folder that already holds the same dataset is completed, not redone.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import mitsuba as mi
import numpy as np

from . import cameras, images, light, scenes
from ..errors import ExistsError, InputError, scene_message
from .frame import BOX, FAR, NEAR, Frame, fit_box, nearest_axis, parse_up
from ..progress import bar as progress_bar

SPLITS = ("train", "val", "test")
FRAMINGS = (None, "auto", "fit", "standard")
MANIFEST = "dataset.json"


@dataclass(frozen=True)
class DatasetSpec:
    scene: str                    # the scene file it was rendered from
    res: int = 400                # width = height, pixels
    train: int = 100
    val: int = 100
    test: int = 200
    spp: int = 256
    test_spp: int | None = None   # the test split's samples per pixel (None: spp): cleaner
                                  # ground truth to score against (128 spp is ~35 dB from 4 096)
    seed: int = 0
    exr: bool = False
    camera_angle_x: float = cameras.DEFAULT_CAMERA_ANGLE_X
    radius: float = 4.0           # field units
    test_elevation_deg: float = 30.0
    up: str | None = None         # the scene's up axis (None: its sensor's, else +z)
    framing: str | None = None    # auto (None) | fit | standard

    def check(self):
        for name in ("res", "spp", "test_spp"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise InputError(f"--{name.replace('_', '-')} must be at least 1 (got {getattr(self, name)})")
        for name in SPLITS:
            if getattr(self, name) < 0:
                raise InputError(f"--{name} must be 0 or more (got {getattr(self, name)})")
        if self.framing not in FRAMINGS:
            raise InputError(f"--framing must be one of {', '.join(f for f in FRAMINGS if f)}, not {self.framing!r}")
        if self.up is not None:
            parse_up(self.up)
        if not 0.0 < self.camera_angle_x < np.pi:
            raise InputError(f"camera_angle_x must be in (0, pi) radians (got {self.camera_angle_x})")

    def split_spp(self, split: str) -> int:
        """Samples per pixel the views of ``split`` are rendered with."""
        return self.test_spp if split == "test" and self.test_spp else self.spp


def poses(spec: DatasetSpec, frame: Frame | None = None) -> dict:
    """Camera-to-world matrices of each split ((N, 4, 4) float64) in the world coordinates
    of ``frame`` (None: the field's); same seed, same poses."""
    rng = np.random.default_rng(spec.seed)
    frame = frame or Frame.identity()
    field = {"train": cameras.hemisphere_poses(spec.train, spec.radius, rng),
             "val": cameras.hemisphere_poses(spec.val, spec.radius, rng),
             "test": cameras.orbit_poses(spec.test, spec.radius, spec.test_elevation_deg)}
    return {k: frame.poses_to_world(np.reshape(v, (-1, 4, 4))) for k, v in field.items()}


def scene_up(scene: mi.Scene, spec: DatasetSpec) -> np.ndarray:
    """``spec.up``, else the up axis of the scene's first sensor (snapped to the nearest
    axis: a camera looking down at an object is tilted), else +Z."""
    if spec.up is not None:
        return parse_up(spec.up)
    if scene.sensors():
        m = np.array(scene.sensors()[0].world_transform().matrix, np.float64).reshape(4, 4)
        return nearest_axis(m[:3, 1])
    return np.array([0.0, 0.0, 1.0])


def scene_box(scene: mi.Scene):
    """(lo, hi) of the scene's shapes that emit no light, or None without any."""
    boxes = [s.bbox() for s in scene.shapes() if not s.is_emitter()]
    boxes = [(np.array(b.min, np.float64).reshape(3), np.array(b.max, np.float64).reshape(3)) for b in boxes]
    boxes = [(lo, hi) for lo, hi in boxes if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)]
    if not boxes:
        return None
    return np.min([b[0] for b in boxes], 0), np.max([b[1] for b in boxes], 0)


def scene_frame(scene: mi.Scene, spec: DatasetSpec) -> tuple:
    """(Frame, near, far in world units) that the dataset of ``scene`` is rendered in."""
    up, box = scene_up(scene, spec), scene_box(scene)
    framing = spec.framing or "auto"
    if framing == "auto":
        inside = box is None or (np.all(box[0] >= -BOX) and np.all(box[1] <= BOX)
                                 and np.all(box[0] <= 0.0) and np.all(box[1] >= 0.0))
        framing = "standard" if inside else "fit"
    if framing == "standard" or box is None:
        lo, hi, near, far = np.full(3, -BOX), np.full(3, BOX), NEAR, FAR
    else:
        lo, hi, near, far = fit_box(box[0], box[1], 0.5 * spec.camera_angle_x, up)
    return Frame.from_box(lo, hi, up), near, far


def _check_manifest(out: Path, spec: DatasetSpec) -> None:
    path = out / MANIFEST
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(f"{path} is unreadable ({e}); remove it or choose another folder") from None
        new = asdict(spec)
        diff = [k for k in new if old.get(k) != new[k]]
        if diff:
            raise ExistsError(
                f"{out} already holds a dataset made with other parameters "
                f"({', '.join(f'{k}: {old.get(k)!r} there, {new[k]!r} asked' for k in diff)}); "
                "choose another folder or remove it")
    elif out.exists() and any(out.iterdir()):
        raise ExistsError(f"{out} is not empty and holds no {MANIFEST}; choose another folder")


def render_dataset(scene: str, out, spec: DatasetSpec | None = None, progress: bool = True) -> dict:
    """Render ``scene`` (name or XML path) into ``out``; returns {'seconds', 'views', 'rendered'}."""
    path = scenes.resolve(scene)
    spec = spec or DatasetSpec(scene=str(path))
    spec.check()
    out = Path(out)
    _check_manifest(out, spec)
    out.mkdir(parents=True, exist_ok=True)
    images.atomic_write_text(out / MANIFEST, json.dumps(asdict(spec), indent=2))

    try:
        scene_obj = mi.load_file(str(path))
    except Exception as e:
        raise InputError(f"Mitsuba cannot load scene {path}: {scene_message(e)}") from None
    sensor = mi.load_dict(cameras.perspective_sensor_dict(
        np.eye(4), spec.res, spec.res, spec.camera_angle_x, spp=spec.spp))
    params = mi.traverse(sensor)

    frame, near, far = scene_frame(scene_obj, spec)
    all_poses = poses(spec, frame)
    jobs = [(split, i, c2w) for split in SPLITS for i, c2w in enumerate(all_poses[split])]
    start, rendered = time.perf_counter(), 0
    bar = progress_bar(jobs, desc=f"rendering {path.stem}", unit="view", disable=not progress)
    for split, i, c2w in bar:
        png = out / split / f"r_{i}.png"
        exr = png.with_suffix(".exr")
        if png.exists() and (exr.exists() or not spec.exr):
            continue
        params["to_world"] = cameras.mitsuba_to_world(c2w)
        params.update()
        seed = (SPLITS.index(split) << 20) + i + (spec.seed << 24)
        rgba = np.array(mi.render(scene_obj, sensor=sensor, spp=spec.split_spp(split), seed=seed), dtype=np.float32)
        write_view(png, rgba, exr=exr if spec.exr else None)
        rendered += 1
    lo, hi = frame.box()
    where = {"aabb": [lo.tolist(), hi.tolist()], "up": frame.up.tolist(), "near": near, "far": far}
    for split in SPLITS:
        write_transforms(out / f"transforms_{split}.json", spec.camera_angle_x,
                         [f"./{split}/r_{i}" for i in range(len(all_poses[split]))], all_poses[split], where)
    light.record(path, out)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "views": len(jobs), "rendered": rendered}


def write_view(png: Path, rgba: np.ndarray, exr: Path | None = None) -> None:
    """Write one film (H, W, 4; linear RGB premultiplied by alpha, as Mitsuba develops it)."""
    alpha = np.clip(rgba[..., 3:4], 0.0, 1.0)
    # NeRF-synthetic PNGs carry straight alpha: undo the film's premultiplication.
    straight = images.unpremultiply(rgba[..., :3], alpha)
    images.write_png(png, np.concatenate([images.linear_to_srgb(straight), alpha], -1))
    if exr is not None:
        images.write_exr(exr, rgba)


def write_transforms(path: Path, camera_angle_x: float, file_paths, poses_, where: dict | None = None) -> None:
    """A NeRF-synthetic transforms file; ``where``: the frame's aabb, up, near, far."""
    frames = [{"file_path": fp, "rotation": 0.0, "transform_matrix": np.asarray(c2w).tolist()}
              for fp, c2w in zip(file_paths, poses_)]
    images.atomic_write_text(path, json.dumps({"camera_angle_x": camera_angle_x, **(where or {}),
                                               "frames": frames}, indent=2))
