"""The live view: viser's OpenCV cameras as this project's poses, the render loop's sizes and
dropped frames (a stand-in clock and renderer), and the viewer against a stand-in client."""
import contextlib
import math
import socket
import types

import numpy as np
import pytest

from mi_nerf.apps import evaluate, liveview, viewer
from mi_nerf.apps.liveview import Camera, LiveView
from mi_nerf.data import cameras
from conftest import free_port


def test_opencv_cameras_are_opengl_poses_with_two_axes_turned(rng):
    for _ in range(20):
        q = rng.normal(size=4)
        r = liveview.quaternion_to_matrix(q)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        back = liveview.matrix_to_quaternion(r)
        np.testing.assert_allclose(back, np.sign(q[0]) * q / np.linalg.norm(q), atol=1e-12)
        c2w = liveview.opencv_to_gl(q, rng.normal(size=3))
        # OpenCV looks down +z with y down; OpenGL down -z with y up: the same view.
        np.testing.assert_allclose(-c2w[:3, 2], r[:, 2], atol=1e-12)
        np.testing.assert_allclose(c2w[:3, 1], -r[:, 1], atol=1e-12)
        wxyz, position = liveview.gl_to_opencv(c2w)
        np.testing.assert_allclose(liveview.opencv_to_gl(wxyz, position), c2w, atol=1e-12)


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def loop(seconds_per_pixel=1e-5, **kwargs):
    """A LiveView whose renders take ``seconds_per_pixel`` of a stand-in clock."""
    clock, shown = Clock(), []

    def render(camera, w, h):
        clock.now += w * h * seconds_per_pixel
        return (w, h)
    view = LiveView(render, lambda image, camera, full: shown.append((image, full)), clock=clock, **kwargs)
    return view, clock, shown


CAM = Camera.of(cameras.look_at((4.0, 0.0, 1.0)), 0.6, 1.0)
CAM2 = Camera.of(cameras.look_at((0.0, 4.0, 1.0)), 0.6, 1.0)


def test_a_still_camera_gets_one_full_frame_and_a_moving_one_the_rate_it_allows():
    view, clock, shown = loop(max_width=512, fps=10.0)
    assert view.step() == "idle"
    view.request(CAM, 800)
    assert view.step() == "moving" and shown[-1] == ((96, 96), False)  # no rate measured yet: the least
    clock.now += 1.0                                                    # it rests
    assert view.step() == "full" and shown[-1] == ((512, 512), True)
    assert view.step() == "idle" and view.due_in() == math.inf
    # Measured: 1e-5 s a pixel, so 10 frames a second is 10 000 pixels: 96 of HEIGHTS' sizes.
    view.request(CAM2, 800)
    assert view.step() == "moving" and shown[-1] == ((96, 96), False)
    view2, clock2, shown2 = loop(seconds_per_pixel=1e-6, max_width=512, fps=10.0)   # 10x as fast
    view2.request(CAM, None)
    view2.step()
    clock2.now += 1.0
    view2.step()
    view2.request(CAM2, None)
    view2.step()
    assert shown2[-1] == ((256, 256), False)   # 1e5 pixels a frame: 316 tall, down to HEIGHTS' 256
    assert view.full_size(CAM, 300) == (300, 300)   # the viewer's own width caps the frame


def test_a_full_frame_whose_camera_moved_is_dropped():
    view, clock, shown = loop()
    view.request(CAM, None)
    view.step()
    clock.now += 1.0

    def render(camera, w, h):   # the camera moves while the full frame renders
        view.request(CAM2, None)
        return (w, h)
    view.render = render
    assert view.step() == "stale" and len(shown) == 1
    view.render = lambda camera, w, h: (w, h)
    assert view.step() == "moving"


def test_a_rendered_frame_is_evaluations_image_of_the_same_camera(field_run):
    pose, w, h, angle = cameras.look_at((3.0, -2.0, 1.2)), 16, 10, 0.7
    fov_y = 2 * math.atan(math.tan(angle / 2) * h / w)
    field = viewer.FieldView(field_run, pose)
    frame = field.render(Camera.of(pose, fov_y, w / h), w, h)
    scene = evaluate.nerf_scene(field_run / "checkpoint.npz", pose, w, h, angle)
    _, srgb, _, _ = next(evaluate.render_views(scene, [pose], progress=False))
    np.testing.assert_allclose(frame, np.clip(srgb[..., :3], 0, 1), atol=1e-4)
    field.show = "opacity"
    assert 0.05 < field.render(Camera.of(pose, fov_y, w / h), w, h).mean() < 0.999


class StandInClient:
    """What the viewer uses of viser's client: its camera, its scene's background, atomic."""

    def __init__(self, client_id=1):
        self.client_id = client_id
        self.camera = types.SimpleNamespace(wxyz=np.array([1.0, 0, 0, 0]), position=np.zeros(3), fov=0.6,
                                            aspect=1.5, on_update=lambda f: setattr(self, "moved", f))
        self.frames = []
        self.scene = types.SimpleNamespace(set_background_image=lambda image, **kw: self.frames.append(image))

    @contextlib.contextmanager
    def atomic(self):
        yield


def test_the_viewer_shows_a_client_its_view_and_saves_paths(field_run, tiny_dataset, tmp_path):
    v = viewer.Viewer(field_run, data=tiny_dataset, port=free_port(), max_width=48, out=tmp_path)
    try:
        client = StandInClient()
        v._connect(client)   # starts behind the first training camera, looking as it looks
        start = v.camera_of(client.camera).pose
        np.testing.assert_allclose(start[:3, :3], v.split.poses[0][:3, :3], atol=1e-9)
        behind = start[:3, 3] - v.split.poses[0][:3, 3]
        assert np.linalg.norm(np.cross(behind, v.split.poses[0][:3, 2])) < 1e-6 < behind @ v.split.poses[0][:3, 2]
        for _ in range(200):
            if client.frames and client.frames[-1].shape[1] == 48:
                break
            v.stopped.wait(0.05)
        assert client.frames[-1].shape == (32, 48, 3) and client.frames[-1].std() > 2   # the field, at rest
        v.add_keyframe(client)
        v.look_through(client, v.split.poses[1])
        client.moved(client.camera)
        v.add_keyframe(client)
        path = viewer.camerapath.read(v.save_path(fps=10.0, width=30))
        assert len(path) == 40 and path.width == 30
        np.testing.assert_allclose(path.poses[[0, -1]], [start, v.split.poses[1]], atol=1e-6)
        assert v.save_view().name == "view_0.png" and (tmp_path / "view_0.exr").exists()
    finally:
        v.stop()


def test_a_taken_port_is_named():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ValueError, match=f"--port {port} is taken"):
            viewer.check_port(port)
