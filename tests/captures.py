"""Small captures made by Mitsuba, so that their truth is known: an object on a textured
table inside a textured room open to the sky, seen by a distorted portrait camera (the
``opencv`` sensor), written as 8-bit JPEGs without alpha with per-frame exposure, and
described by a transforms.json in Instant-NGP's layout or in nerfstudio's."""
import json

import imageio.v3 as iio
import mitsuba as mi
import numpy as np
from skimage.transform import resize

from mi_nerf.data import cameras, images
from mi_nerf.plugins import sensor

W, H = 72, 128                       # portrait, 9:16
INTRINSICS = np.array([98.0, 97.2, 37.3, 61.1, 0.05, -0.08, 0.0, 1e-3, -1.2e-3])
CENTRE = np.array([3.0, 1.0, -2.0])  # the object, in the capture's coordinates (Y-up)
UP = np.array([0.0, 1.0, 0.0])
FRAMES = 10
# nerfstudio's usual orientation fix: its transforms are A @ the capture's (COLMAP's) poses.
APPLIED = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])


def _diffuse(texture_scale=None, rgb=(0.6, 0.6, 0.6), rgb2=(0.2, 0.25, 0.3)):
    if texture_scale is None:
        reflectance = {"type": "rgb", "value": list(rgb)}
    else:
        reflectance = {"type": "checkerboard", "color0": {"type": "rgb", "value": list(rgb)},
                       "color1": {"type": "rgb", "value": list(rgb2)},
                       "to_uv": mi.ScalarTransform4f().scale([texture_scale, texture_scale, 1.0])}
    return {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": reflectance}}


def scene_dict() -> dict:
    """The room (walls 3 m from the object), the table and the object, Y-up, off the origin."""
    t = mi.ScalarTransform4f
    c = CENTRE.tolist()
    shapes = {
        "floor": {"type": "rectangle", "to_world": t().translate([c[0], 0.0, c[2]]) @ t().rotate([1, 0, 0], -90)
                  @ t().scale(3.0), "bsdf": _diffuse(6, (0.5, 0.45, 0.4))},
        "table": {"type": "cube", "to_world": t().translate([c[0], 0.7, c[2]]) @ t().scale([0.6, 0.05, 0.4]),
                  "bsdf": _diffuse(8, (0.7, 0.5, 0.3), (0.3, 0.2, 0.1))},
        "ball": {"type": "sphere", "center": [c[0] - 0.12, 0.93, c[2]], "radius": 0.18,
                 "bsdf": _diffuse(None, (0.8, 0.15, 0.1))},
        "box": {"type": "cube", "to_world": t().translate([c[0] + 0.2, 0.88, c[2] + 0.05]) @ t().scale(0.13),
                "bsdf": _diffuse(None, (0.1, 0.3, 0.8))},
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
    }
    for k, (axis, angle, offset) in enumerate([((0, 1, 0), 0, (0, 1.5, -3)), ((0, 1, 0), 180, (0, 1.5, 3)),
                                               ((0, 1, 0), 90, (-3, 1.5, 0)), ((0, 1, 0), -90, (3, 1.5, 0))]):
        shapes[f"wall{k}"] = {"type": "rectangle", "bsdf": _diffuse(4, (0.75, 0.75, 0.7), (0.35, 0.4, 0.45)),
                              "to_world": t().translate([c[0] + offset[0], offset[1], c[2] + offset[2]])
                              @ t().rotate(list(axis), angle) @ t().scale([3.0, 1.5, 1.0])}
    return {"type": "scene", "integrator": {"type": "path", "max_depth": 3}, **shapes}


def camera(size: float = 1) -> tuple:
    """(width, height, intrinsics) of the camera at ``size`` times the tests' resolution
    (7.5: a phone's 540x960)."""
    return int(round(W * size)), int(round(H * size)), np.concatenate([INTRINSICS[:4] * size, INTRINSICS[4:]])


def noise_bitmap(seed: int, rgb, res: int = 512):
    """A texture with detail at every scale (value noise, octaves 4 to 256 texels across, equal
    weights, bilinear): what structure from motion needs, where a checkerboard repeats."""
    rng = np.random.default_rng(seed)
    value = np.zeros((res, res))
    for octave in (4, 8, 16, 32, 64, 128, 256):
        value += resize(rng.random((octave, octave)), (res, res), order=1, mode="reflect")
    value = (value - value.min()) / (value.max() - value.min())
    return mi.Bitmap(np.clip(np.asarray(rgb)[None, None] * (0.35 + 0.9 * value[..., None]), 0, 1).astype(np.float32))


def textured_scene_dict() -> dict:
    """The room with noise textures in place of the checkerboards, seen without light (the
    albedo, noise free): photos for structure from motion."""
    scene = scene_dict()
    for k, name in enumerate(("floor", "table", "wall0", "wall1", "wall2", "wall3")):
        rgb = scene[name]["bsdf"]["bsdf"]["reflectance"]["color0"]["value"]
        scene[name]["bsdf"] = {"type": "diffuse", "reflectance": {"type": "bitmap", "bitmap": noise_bitmap(k, rgb)}}
    scene["integrator"] = {"type": "aov", "aovs": "albedo:albedo"}
    return scene


def render_textured(folder, frames: int = 30, width: int = 320, height: int = 240, spp: int = 16) -> np.ndarray:
    """``frames`` photos of the textured room from ``poses(frames)`` through a pinhole of focal
    length 0.8 height, as JPEGs ``folder``/frame_<i>.jpg; returns the poses."""
    folder.mkdir(parents=True, exist_ok=True)
    scene = mi.load_dict(textured_scene_dict())
    c2w = poses(frames)
    fov = 2.0 * np.arctan(0.5 * width / (0.8 * height))
    for i, pose in enumerate(c2w):
        cam = mi.load_dict(cameras.perspective_sensor_dict(pose, width, height, fov, spp=spp))
        rgb = np.array(mi.render(scene, sensor=cam, spp=spp, seed=i))[..., :3]
        srgb = np.round(np.clip(images.linear_to_srgb(rgb), 0, 1) * 255).astype(np.uint8)
        iio.imwrite(folder / f"frame_{i:04d}.jpg", srgb, extension=".jpg", quality=95)
    return c2w


def poses(count: int = FRAMES) -> np.ndarray:
    """(count, 4, 4) OpenGL camera-to-world poses orbiting the object at 1.4 m, Y-up."""
    out = []
    for i in range(count):
        phi = 2.0 * np.pi * i / count
        eye = CENTRE + [1.4 * np.cos(phi), 0.35 + 0.25 * np.sin(3 * phi), 1.4 * np.sin(phi)]
        out.append(cameras.look_at(eye, target=CENTRE + [0.0, -0.05, 0.0], up=UP))
    return np.stack(out)


def exposures(count: int = FRAMES, amplitude: float = 0.2) -> np.ndarray:
    """Each frame's exposure (a phone adjusts it): a factor on linear radiance."""
    return 1.0 + amplitude * np.sin(np.arange(count) * 1.7)


def render(folder, spp: int = 4, size: float = 1, frames: int = FRAMES, amplitude: float = 0.2,
           held_out_spp: int | None = None) -> dict:
    """Render the frames into ``folder/images/frame_<i>.jpg``; returns what was rendered with.
    ``held_out_spp``: the samples per pixel of every 8th frame (the held-out ones), for
    cleaner ground truth to score against."""
    w, h, intrinsics = camera(size)
    scene = mi.load_dict({**scene_dict(), "sensor": sensor.sensor_dict(np.eye(4), w, h, intrinsics, spp=spp)})
    cam = scene.sensors()[0]
    (folder / "images").mkdir(parents=True, exist_ok=True)
    c2w = poses(frames)
    for i, (pose, exposure) in enumerate(zip(c2w, exposures(frames, amplitude))):
        cam.set_view(cameras.mitsuba_to_world(pose), intrinsics)
        n = held_out_spp if held_out_spp and i % 8 == 0 else spp
        rgb = np.array(mi.render(scene, sensor=cam, spp=n, seed=i))[..., :3] * exposure
        srgb = np.round(np.clip(images.linear_to_srgb(rgb), 0, 1) * 255).astype(np.uint8)
        iio.imwrite(folder / "images" / f"frame_{i:04d}.jpg", srgb, extension=".jpg", quality=95)
    return {"poses": c2w, "intrinsics": intrinsics}


def write_ngp(folder, scale: float = 0.5, size: float = 1, frames: int = FRAMES) -> None:
    """Instant-NGP's layout: global intrinsics, paths without extensions, scale and offset
    that put its unit cube about the object, aabb_scale for the room."""
    offset = 0.5 - scale * CENTRE
    w, h, intrinsics = camera(size)
    fx, fy, cx, cy, k1, k2, _, p1, p2 = intrinsics.tolist()
    meta = {"fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": w, "h": h, "k1": k1, "k2": k2, "p1": p1, "p2": p2,
            "aabb_scale": 4, "scale": scale, "offset": offset.tolist(),
            "frames": [{"file_path": f"images/frame_{i:04d}", "transform_matrix": p.tolist()}
                       for i, p in enumerate(poses(frames))]}
    (folder / "transforms.json").write_text(json.dumps(meta, indent=1))


def write_nerfstudio(folder, test=(1, 5), size: float = 1, frames: int = FRAMES) -> None:
    """nerfstudio's layout: OPENCV camera model, per-frame intrinsics, applied_transform, and
    split file lists (``test``: the held-out frames; None: every 8th, as without lists)."""
    w, h, intrinsics = camera(size)
    fx, fy, cx, cy, k1, k2, _, p1, p2 = intrinsics.tolist()
    test = range(0, frames, 8) if test is None else test
    entries = [{"file_path": f"images/frame_{i:04d}.jpg", "transform_matrix": (APPLIED @ p).tolist(),
               "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": w, "h": h}
              for i, p in enumerate(poses(frames))]
    names = [f["file_path"] for f in entries]
    meta = {"camera_model": "OPENCV", "k1": k1, "k2": k2, "p1": p1, "p2": p2,
            "applied_transform": APPLIED[:3].tolist(), "frames": entries,
            "train_filenames": [n for i, n in enumerate(names) if i not in test],
            "test_filenames": [names[i] for i in test]}
    (folder / "transforms.json").write_text(json.dumps(meta, indent=1))
