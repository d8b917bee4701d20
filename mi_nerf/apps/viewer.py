"""``mi-nerf view``: a trained field (or a scene with the nerf integrator) live in the browser.

A viser server (the library nerfstudio's viewer is built on) on ``http://localhost:PORT``. Each
browser tab's camera goes anywhere (the field is sampled wherever a ray crosses its box), and
one thread, which owns every Mitsuba call, renders it through the ``nerf`` integrator by
``liveview.LiveView``'s rules (small frames at the target rate while the camera moves, one full
frame once it rests, stale frames dropped) into the page's background. Controls: what to show
(RGB, depth, opacity), the resolution cap, the training cameras as frustums (with ``data``;
clicking one looks through it), saving the current view (PNG and EXR) and the mesh into the run,
and a camera-path editor: keyframes from the current view, the duration, saved as nerfstudio's
camera-path JSON, which ``mi-nerf render RUN OUT.mp4 --camera-path`` renders.
"""
from __future__ import annotations

import socket
import threading
from pathlib import Path

import mitsuba as mi
import numpy as np

from .. import data as datasets
from ..data import camerapath, cameras, images
from ..errors import InputError
from . import video
from .liveview import Camera, LiveView, gl_to_opencv, opencv_to_gl

SHOW = ("RGB", "depth", "opacity")


def check_port(port: int) -> None:
    """Refuse, by name, a port another program holds on localhost."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise InputError(f"--port {port} is taken by another program; choose another") from None


class FieldView:
    """Renders ``source`` (a run, a checkpoint or a scene XML) for any camera: one sensor per
    image size (few sizes: ``liveview.HEIGHTS``), moved to each camera."""

    def __init__(self, source, start_pose, show: str = "RGB"):
        first = camerapath.CameraPath(start_pose[None], np.array([60.0]), 64, 48, 1.0)
        self.scene, _, self.spp = video.path_scene(source, first, aovs="depth,opacity")
        self.sensors, self.show = {}, show
        self.last = None   # the last full frame: (linear rgb, camera)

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


class Viewer:
    """The server, its controls and the render thread (the module's description)."""

    def __init__(self, source, data=None, port: int = 7007, max_width: int = 512, fps: float = 10.0,
                 out=None):
        import viser
        check_port(port)
        self.source, self.out = Path(source), Path(out or (Path(source) if Path(source).is_dir() else "."))
        self.split = datasets.load_split(data, "train") if data is not None else None
        start = self._start_pose()
        self.field = FieldView(source, start)
        self.start, self.max_width, self.fps = start, max_width, fps
        self.keyframes, self.views, self.pending_show = [], {}, None
        self.show_lock = threading.Lock()  # the GUI's thread sets pending_show, the render thread takes it
        self.wake = threading.Event()   # set by any viewer's camera or setting
        self.server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        self.port = port
        up = self.split.frame.up if self.split is not None else np.array([0.0, 0.0, 1.0])
        self.server.scene.set_up_direction(tuple(float(v) for v in up))
        self._controls()
        self._frustums()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(lambda client: self.views.pop(client.client_id, None))
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self._loop, daemon=True, name="mi-nerf view renderer")
        self.thread.start()

    def _start_pose(self) -> np.ndarray:
        """The first view: the first training camera, stepped back along its axis by half its
        distance from the cameras' centre (the frustums in view); without data, one of the
        standard frame's cameras."""
        if self.split is None:
            return cameras.look_at((4.0, -4.0, 3.0))
        c2w = self.split.poses[0].copy()
        centre = np.median(self.split.poses[:, :3, 3], axis=0)
        c2w[:3, 3] += c2w[:3, 2] * 0.5 * np.linalg.norm(c2w[:3, 3] - centre)
        return c2w

    @property
    def url(self) -> str:
        return f"http://localhost:{self.port}"

    def _controls(self) -> None:
        gui = self.server.gui
        self.show = gui.add_dropdown("Show", SHOW, initial_value="RGB")
        self.cap = gui.add_slider("Resolution cap", 32, max(1024, self.max_width), 32, self.max_width)
        self.status = gui.add_markdown("")
        save = gui.add_button("Save view (PNG, EXR)")
        self.seconds = gui.add_number("Path seconds", 4.0, min=0.5, max=600.0, step=0.5)
        add = gui.add_button("Add keyframe")
        save_path = gui.add_button("Save camera path")
        self.show.on_update(lambda _: self._refresh(show=self.show.value))
        self.cap.on_update(lambda _: self._refresh())
        save.on_click(lambda _: self.save_view())
        add.on_click(lambda event: self.add_keyframe(event.client))
        save_path.on_click(lambda _: self.save_path())

    def _frustums(self) -> None:
        if self.split is None:
            return
        s = self.split
        fov_y = 2.0 * np.arctan(np.tan(s.camera_angle_x / 2.0) * s.height / s.width)
        scale = 0.05 * float(np.median(np.linalg.norm(s.poses[:, :3, 3] - np.median(s.poses[:, :3, 3], 0), axis=1)))
        for i, c2w in enumerate(s.poses):
            wxyz, position = gl_to_opencv(c2w)
            handle = self.server.scene.add_camera_frustum(f"/cameras/{i}", fov=float(fov_y), aspect=s.width / s.height,
                                                          scale=max(scale, 1e-3), wxyz=wxyz, position=position)
            handle.on_click(lambda event, c2w=c2w: self.look_through(event.client, c2w))

    def look_through(self, client, c2w) -> None:
        """Put ``client``'s camera where a training camera is."""
        wxyz, position = gl_to_opencv(c2w)
        with client.atomic():
            client.camera.wxyz, client.camera.position = wxyz, position

    def _connect(self, client) -> None:
        view = LiveView(self.field.render, lambda image, camera, full, c=client: self._show(c, image, full),
                        fps=self.fps, max_width=int(self.cap.value), wake=self.wake)
        self.views[client.client_id] = (client, view)
        self.look_through(client, self.start)
        client.camera.on_update(lambda cam: view.request(self.camera_of(cam), None))
        view.request(self.camera_of(client.camera), None)

    @staticmethod
    def camera_of(cam) -> Camera:
        return Camera.of(opencv_to_gl(cam.wxyz, cam.position), cam.fov, cam.aspect)

    def _show(self, client, image, full: bool) -> None:
        client.scene.set_background_image(np.round(image * 255).astype(np.uint8), format="jpeg", jpeg_quality=90)
        h, w = image.shape[:2]
        self.status.content = f"{w}x{h}{'' if full else ' (moving)'}"

    def _refresh(self, show=None) -> None:
        for _, view in list(self.views.values()):
            view.max_width = int(self.cap.value)
            view.refresh()
        if show is not None:
            with self.show_lock:
                self.pending_show = show
        self.wake.set()

    def _loop(self) -> None:
        """The render thread: every viewer's due frame, else sleep until one is due."""
        while not self.stopped.is_set():
            with self.show_lock:
                show, self.pending_show = self.pending_show, None
            if show is not None:
                self.field.show = show
            views = [view for _, view in list(self.views.values())]
            if not any([view.step() != "idle" for view in views]):
                self.wake.wait(min([v.due_in() for v in views] + [0.25]))
                self.wake.clear()

    def save_view(self) -> Path | None:
        """The last full frame as PNG (sRGB) and EXR (linear) in the run's folder."""
        if self.field.last is None:
            return None
        img = self.field.last[0]
        n = len(list(self.out.glob("view_*.png")))
        images.write_png(self.out / f"view_{n}.png", images.linear_to_srgb(np.clip(img[..., :3], 0, None)))
        images.write_exr(self.out / f"view_{n}.exr", img[..., :4])
        return self.out / f"view_{n}.png"

    def add_keyframe(self, client) -> None:
        self.keyframes.append(self.camera_of(client.camera))

    def save_path(self, fps: float = 24.0, width: int = 640) -> Path | None:
        """The keyframes as a camera path (``camerapath.from_keyframes``) in the run's folder."""
        if len(self.keyframes) < 2:
            return None
        path = camerapath.from_keyframes([k.pose for k in self.keyframes], float(np.degrees(self.keyframes[0].fov_y)),
                                         width, round(width / self.keyframes[0].aspect), float(self.seconds.value), fps)
        camerapath.write(self.out / "camera_path.json", path)
        return self.out / "camera_path.json"

    def stop(self) -> None:
        self.stopped.set()
        self.thread.join(timeout=10)
        self.server.stop()
