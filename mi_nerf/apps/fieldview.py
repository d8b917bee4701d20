"""What the live viewer renders: a run, a checkpoint or a scene with the nerf integrator, for
any camera (``liveview.Camera``), as RGB, depth or opacity, through one Mitsuba sensor per image
size; and the settings the page changes on its nerf integrator (the transport, a crop box)."""
from __future__ import annotations

from pathlib import Path

import mitsuba as mi
import numpy as np

from ..data import camerapath, cameras, images
from . import video
from .liveview import Camera


class FieldView:
    """Renders ``source`` (a run, a checkpoint or a scene XML) for any camera: one sensor per
    image size (few sizes: ``liveview.HEIGHTS``), moved to each camera; ``crop`` and the
    transport set on its nerf integrator."""

    def __init__(self, source, start_pose, show: str = "RGB"):
        first = camerapath.CameraPath(start_pose[None], np.array([60.0]), 64, 48, 1.0)
        self.scene, _, self.spp = video.path_scene(source, first, aovs="depth,opacity")
        self.sensors, self.show = {}, show
        self.last = None   # the last full frame: (linear rgb, camera)
        integrator = self.scene.integrator()
        self.renderer = getattr(integrator, "renderer", None)   # None: not the nerf integrator
        self.scene_file = Path(source).suffix.lower() == ".xml" and self.renderer is not None
        self._whole = self.renderer is not None and self.renderer.whole

    @property
    def transport(self) -> str:
        return getattr(self.scene.integrator(), "transport", "camera")

    @transport.setter
    def transport(self, kind: str) -> None:
        self.scene.integrator().transport = kind
        self.renderer.whole = self._whole and kind == "camera"   # (as the integrator chooses)

    def box(self) -> tuple:
        """(lo, hi) (3,) the scene-space box around the field's box (a crop's starting value)."""
        b = self.renderer.field.bound
        placed = self.renderer.placement
        return _box_through(np.linalg.inv(placed.inverse) if placed else np.eye(4), np.full(3, -b), np.full(3, b))

    def field_crop(self, lo, hi) -> list:
        """Export's crop (x0 y0 z0 x1 y1 z1, field units): the field-frame box around the
        scene-space box [lo, hi]."""
        placed = self.renderer.placement
        return np.concatenate(_box_through(placed.inverse if placed else np.eye(4), lo, hi)).tolist()

    def _sensor(self, width: int, height: int, aovs: bool):
        key = (width, height, aovs)
        if key not in self.sensors:
            d = cameras.perspective_sensor_dict(np.eye(4), width, height, 1.0, spp=self.spp)
            d["film"]["pixel_format"] = "rgba"
            self.sensors[key] = mi.load_dict(d)
        return self.sensors[key]

    def render(self, camera: Camera, width: int, height: int) -> np.ndarray:
        """The sRGB image (height, width, 3) float32 of what ``show`` asks for."""
        sensor = self._sensor(width, height, self.show != "RGB")
        params = mi.traverse(sensor)
        params["to_world"] = cameras.mitsuba_to_world(camera.pose)
        params["x_fov"] = float(np.degrees(camera.fov_x))
        params.update()
        img = np.array(mi.render(self.scene, sensor=sensor, spp=self.spp), dtype=np.float32)
        self.last = (img, camera)
        if self.show == "RGB" or img.shape[-1] < 6:
            return np.clip(images.linear_to_srgb(np.clip(img[..., :3], 0, None)), 0, 1)
        opacity = np.clip(img[..., 5], 0, 1)
        if self.show == "opacity":
            return np.repeat(opacity[..., None], 3, -1)
        d = images.unpremultiply(img[..., 4], opacity)
        valid = opacity > 0.5
        lo, hi = np.percentile(d[valid], [1, 99]) if valid.any() else (0.0, 1.0)
        shade = np.where(valid, 1.0 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1), 0.0)
        return np.repeat(shade[..., None], 3, -1).astype(np.float32)


def _box_through(m, lo, hi) -> tuple:
    """(lo, hi) (3,) the axis-aligned box around the box [lo, hi] moved by the 4x4 ``m``."""
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    moved = (corners @ np.asarray(m).T)[:, :3]
    return moved.min(0), moved.max(0)
