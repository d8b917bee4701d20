"""``mi-nerf view``: a trained field (or a scene with the nerf integrator) live in the browser.

A viser server (the library nerfstudio's viewer is built on) on ``http://localhost:PORT``. Each
browser tab's camera goes anywhere (the field is sampled wherever a ray crosses its box), and
one thread, which owns every Mitsuba call, renders it through the ``nerf`` integrator by
``liveview.LiveView``'s rules (small frames at the target rate while the camera moves, one full
frame once it rests, stale frames dropped) into the page's background. What the page asks of
Mitsuba (a setting, an export) is queued to that thread (``call``). That thread is the
viewer's own (``start``), or the caller's, which renders what is due with ``pump``
(``trainview``: between training steps).

Controls: what to show (RGB, depth, opacity), the resolution cap, in a scene the transport
(camera or path), a crop box (the scene's coordinates; drawn as a wire box) outside which the
field is not sampled, the training cameras as frustums (with ``data``; clicking one looks
through it), saving the current view (PNG and EXR) and the field's mesh within the crop
(``export``) into the run, and a camera-path editor: keyframes from the current view, the
duration, a preview that flies the camera along the path, saved as and loaded from nerfstudio's
camera-path JSON (``camera_path.json`` in the run), which ``mi-nerf render RUN OUT.mp4
--camera-path`` renders.
"""
from __future__ import annotations

import contextlib
import io
import queue
import socket
import threading
import time
from pathlib import Path

import numpy as np

from .. import data as datasets
from ..data import camerapath, cameras, images
from ..errors import InputError
from ..train import rundir
from . import export
from .fieldview import FieldView
from .liveview import Camera, LiveView, gl_to_opencv, opencv_to_gl

SHOW = ("RGB", "depth", "opacity")
TRANSPORTS = ("camera", "path")
PREVIEW_FPS = 10.0   # the path preview's camera updates per second


def check_port(port: int) -> None:
    """Refuse, by name, a port another program holds on localhost."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            raise InputError(f"--port {port} is taken by another program; choose another") from None


class Viewer:
    """The server, its controls and the render loop (the module's description). ``data``: the
    dataset (a folder, or its training ``Split``) whose cameras show as frustums, or None;
    ``field``: a ``FieldView`` to show instead of one of ``source``; ``thread``: start the
    render thread."""

    def __init__(self, source, data=None, port: int = 7007, max_width: int = 512, fps: float = 10.0,
                 out=None, field=None, thread: bool = True):
        import viser
        check_port(port)
        self.source, self.out = Path(source), Path(out or (Path(source) if Path(source).is_dir() else "."))
        self.split = data if isinstance(data, datasets.Split) or data is None else datasets.load_split(data, "train")
        start = self._start_pose()
        self.field = field or FieldView(source, start)
        self.start_pose, self.max_width, self.fps, self.share = start, max_width, fps, 1.0
        self.keyframes, self.views, self.tasks = [], {}, queue.SimpleQueue()
        self.wake = threading.Event()   # set by any viewer's camera or setting
        with contextlib.redirect_stdout(io.StringIO()):   # (viser's banner, verbose or not: the URL is ours)
            self.server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
        self.port = port
        up = self.split.frame.up if self.split is not None else np.array([0.0, 0.0, 1.0])
        self.server.scene.set_up_direction(tuple(float(v) for v in up))
        self._controls()
        self._crop_controls()
        self._path_controls()
        self._frustums()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(lambda client: self.views.pop(client.client_id, None))
        self.stopped, self.thread = threading.Event(), None
        if thread:
            self.start()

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
        show = gui.add_dropdown("Show", SHOW, initial_value="RGB")
        self.cap = gui.add_slider("Resolution cap", 32, max(1024, self.max_width), 32, self.max_width)
        self.status = gui.add_markdown("")
        show.on_update(lambda _: self._setting(lambda: setattr(self.field, "show", show.value)))
        self.cap.on_update(lambda _: self._setting(lambda: None))
        if self.field.scene_file:
            transport = gui.add_dropdown("Transport", TRANSPORTS, initial_value=self.field.transport)
            transport.on_update(lambda _: self._setting(lambda: setattr(self.field, "transport", transport.value)))
        gui.add_button("Save view (PNG, EXR)").on_click(lambda _: self.save_view())
        if self.field.renderer is not None and not self.field.scene_file:
            mesh = gui.add_button("Export mesh (PLY, within the crop)")
            mesh.on_click(lambda _: self._queue(self.export_mesh))

    def _crop_controls(self) -> None:
        self.crop_on, self.crop_handle = None, None
        if self.field.renderer is None:
            return
        lo, hi = (np.round(v, 3) for v in self.field.box())
        with self.server.gui.add_folder("Crop box", expand_by_default=False):
            self.crop_on = self.server.gui.add_checkbox("Crop", False)
            self.crop_lo = self.server.gui.add_vector3("Min", tuple(lo), step=0.01)
            self.crop_hi = self.server.gui.add_vector3("Max", tuple(hi), step=0.01)
        for handle in (self.crop_on, self.crop_lo, self.crop_hi):
            handle.on_update(lambda _: self.set_crop(self.crop_box()))

    def crop_box(self):
        """The page's crop box (lo, hi) in the scene's coordinates, or None (off)."""
        if self.crop_on is None or not self.crop_on.value:
            return None
        lo, hi = np.array(self.crop_lo.value, np.float64), np.array(self.crop_hi.value, np.float64)
        return (np.minimum(lo, hi), np.maximum(lo, hi))

    def set_crop(self, box) -> None:
        """Crop the field to ``box`` ((lo, hi), or None for none), drawn as a wire box."""
        if self.crop_handle is not None:
            self.crop_handle.remove()
            self.crop_handle = None
        if box is not None:
            lo, hi = box
            self.crop_handle = self.server.scene.add_box(
                "/crop", color=(255, 200, 0), dimensions=tuple(float(v) for v in hi - lo), wireframe=True,
                position=tuple(float(v) for v in 0.5 * (lo + hi)))
        self._setting(lambda: setattr(self.field.renderer, "crop", box))

    def _path_controls(self) -> None:
        gui = self.server.gui
        with gui.add_folder("Camera path"):
            self.seconds = gui.add_number("Seconds", 4.0, min=0.5, max=600.0, step=0.5)
            self.path_file = gui.add_text("File", "camera_path.json")
            self.path_status = gui.add_markdown("")
            buttons = {"Add keyframe": lambda event: self.add_keyframe(event.client),
                       "Clear keyframes": lambda _: self.keyframes.clear() or self._path_said(),
                       "Preview": lambda event: self.preview(event.client),
                       "Save camera path": lambda _: self.save_path(),
                       "Load camera path": lambda _: self.load_path()}
            for label, action in buttons.items():
                gui.add_button(label).on_click(action)

    def _path_said(self, extra: str = "") -> None:
        self.path_status.content = f"{len(self.keyframes)} keyframes{extra}"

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
        view.share = self.share
        self.views[client.client_id] = (client, view)
        self.look_through(client, self.start_pose)
        client.camera.on_update(lambda cam: view.request(self.camera_of(cam), None))
        view.request(self.camera_of(client.camera), None)

    @staticmethod
    def camera_of(cam) -> Camera:
        return Camera.of(opencv_to_gl(cam.wxyz, cam.position), cam.fov, cam.aspect)

    def _show(self, client, image, full: bool) -> None:
        client.scene.set_background_image(np.round(image * 255).astype(np.uint8), format="jpeg", jpeg_quality=90)
        h, w = image.shape[:2]
        self.status.content = f"{w}x{h}{'' if full else ' (moving)'}"

    def _queue(self, fn, done=None) -> None:
        """Run ``fn`` on the render thread (``pump``; ``done``: ``call``'s reply)."""
        self.tasks.put((fn, done))
        self.wake.set()

    def _setting(self, change) -> None:
        """Apply ``change`` on the render thread, then every viewer's frame again at full size."""
        def apply():
            change()
            self.refresh()
        self._queue(apply)

    def refresh(self) -> None:
        """Every viewer's current camera again at full size (the field or a setting changed)."""
        for _, view in list(self.views.values()):
            view.max_width, view.share = int(self.cap.value), self.share
            view.refresh()
        self.wake.set()

    def call(self, fn):
        """``fn()``'s value, run on the render thread (now, if there is none)."""
        if self.thread is None or threading.current_thread() is self.thread:
            return fn()
        done = [threading.Event(), None, None]
        self._queue(fn, done)
        done[0].wait()
        if done[2] is not None:
            raise done[2]
        return done[1]

    def pump(self) -> bool:
        """The queued tasks, then one due frame for every viewer: whether anything ran."""
        ran = False
        while not self.tasks.empty():
            fn, done = self.tasks.get()
            ran = True
            try:
                value = fn()
                if done is not None:
                    done[1] = value
            except Exception as err:   # a task's user error belongs to the page, not the loop
                if done is None:
                    self.status.content = f"error: {err}"
                else:
                    done[2] = err
            if done is not None:
                done[0].set()
        views = [view for _, view in list(self.views.values())]
        return any([view.step() != "idle" for view in views]) or ran

    def due_in(self) -> float:
        return min([v.due_in() for _, v in list(self.views.values())] + [0.25])

    def start(self) -> None:
        """Start the render thread (the viewer's own loop)."""
        self.thread = threading.Thread(target=self._loop, daemon=True, name="mi-nerf view renderer")
        self.thread.start()

    def _loop(self) -> None:
        """The render thread: what is due, else sleep until something is."""
        while not self.stopped.is_set():
            if not self.pump():
                self.wake.wait(self.due_in())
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

    def checkpoint(self) -> Path:
        """The checkpoint the mesh is exported from (a training view saves the field first)."""
        return self.source if self.source.suffix == ".npz" else rundir.checkpoint_path(self.source)

    def export_mesh(self, res: int | None = None) -> Path:
        """The field's mesh (``export``: PLY and its scene; ``res``: its lattice, else export's
        default) within the crop box, in the run's folder as mesh_N.ply; on the render thread."""
        box = self.crop_box()
        crop = None if box is None else self.field.field_crop(*box)
        out = self.out / f"mesh_{len(list(self.out.glob('mesh_*.ply')))}.ply"
        info = export.export(self.checkpoint(), out, res=res, crop=crop)
        self.status.content = f"{out.name}: {info['vertices']} vertices"
        return out

    def add_keyframe(self, client) -> None:
        self.keyframes.append(self.camera_of(client.camera))
        self._path_said()

    def path(self, fps: float = 24.0, width: int = 640) -> camerapath.CameraPath | None:
        """The keyframes' camera path (``camerapath.from_keyframes``), or None under two."""
        if len(self.keyframes) < 2:
            return None
        first = self.keyframes[0]
        return camerapath.from_keyframes([k.pose for k in self.keyframes], float(np.degrees(first.fov_y)),
                                         width, round(width / first.aspect), float(self.seconds.value), fps)

    def save_path(self, fps: float = 24.0, width: int = 640) -> Path | None:
        """The keyframes as a camera path in the run's folder (the page's file name)."""
        path = self.path(fps, width)
        if path is None:
            self._path_said(": two are needed to save a path")
            return None
        file = self.out / Path(self.path_file.value).name
        camerapath.write(file, path)
        self._path_said(f": saved {file.name}")
        return file

    def load_path(self) -> int:
        """The keyframes of the page's camera-path file (``camerapath.keyframes_of``); how many."""
        file = self.out / Path(self.path_file.value).name
        try:
            path = camerapath.read(file)
        except (InputError, FileNotFoundError) as err:
            self._path_said(f": {err}")
            return 0
        fov_y, aspect = np.radians(float(path.fov[0])), path.width / path.height
        self.keyframes = [Camera.of(p, fov_y, aspect) for p in camerapath.keyframes_of(path)]
        self.seconds.value = float(path.seconds)
        self._path_said(f": loaded {file.name}")
        return len(self.keyframes)

    def preview(self, client, sleep=time.sleep) -> threading.Thread | None:
        """Fly ``client``'s camera along the path, ``PREVIEW_FPS`` poses a second (a thread)."""
        path = self.path(PREVIEW_FPS)
        if path is None:
            self._path_said(": two are needed to preview a path")
            return None

        def fly():
            for c2w in path.poses:
                self.look_through(client, c2w)
                sleep(1.0 / PREVIEW_FPS)
        thread = threading.Thread(target=fly, daemon=True, name="mi-nerf view path preview")
        thread.start()
        return thread

    def stop(self) -> None:
        self.stopped.set()
        self.wake.set()
        if self.thread is not None:
            self.thread.join(timeout=10)
        self.server.stop()
