"""The live view: viser's OpenCV cameras as this project's poses, the render loop's sizes and
dropped frames (a stand-in clock and renderer), and the viewer against a stand-in client."""
import math
import socket

import mitsuba as mi
import numpy as np
import pytest

from mi_nerf import fields
from mi_nerf.apps import evaluate, export, fieldview, liveview, viewer
from mi_nerf.apps.liveview import Camera, LiveView
from mi_nerf.data import cameras
from mi_nerf.train import checkpoint
from conftest import SMALL, StandInClient, free_port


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
    field = fieldview.FieldView(field_run, pose)
    frame = field.render(Camera.of(pose, fov_y, w / h), w, h)
    scene = evaluate.nerf_scene(field_run / "checkpoint.npz", pose, w, h, angle)
    _, srgb, _, _ = next(evaluate.render_views(scene, [pose], progress=False))
    np.testing.assert_allclose(frame, np.clip(srgb[..., :3], 0, 1), atol=1e-4)
    field.show = "opacity"
    assert 0.05 < field.render(Camera.of(pose, fov_y, w / h), w, h).mean() < 0.999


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
        v.keyframes = v.keyframes[:1]
        assert v.load_path() == 2 and v.keyframes[1].pose == pytest.approx(v.split.poses[1], abs=1e-6)
        flown = []
        v.look_through = lambda c, c2w: flown.append(c2w)
        v.preview(client, sleep=lambda s: None).join()   # the preview flies the path's poses
        assert len(flown) == 40 and np.allclose(flown[-1], v.split.poses[1], atol=1e-6)
    finally:
        v.stop()


def test_a_crop_box_from_the_page_crops_the_render_and_the_mesh(tmp_path):
    """The page's crop box (the scene's coordinates) reaches the integrator on the render thread,
    and the mesh button exports within it (a field dense everywhere, its density about the
    export's threshold, so that the mesh lies all over the box: its bias is the density's)."""
    f = fields.ClassicField(**SMALL, seed=4)
    b = f.params["sigma_feature.bias"].numpy().copy()
    b[0, 0] = 0.0
    f.set_params({"sigma_feature.bias": mi.TensorXf(b)})
    x = np.random.default_rng(0).uniform(-0.5, 0.5, (4096, 3)).astype(np.float32)
    b[0, 0] = export.default_threshold({}) - np.median(np.array(f.density(mi.Point3f(*x.T))))
    f.set_params({"sigma_feature.bias": mi.TensorXf(b)})
    checkpoint.save(tmp_path / "checkpoint.npz", f)
    v = viewer.Viewer(tmp_path, port=free_port(), max_width=32, out=tmp_path)
    try:
        lo, hi = v.field.box()
        np.testing.assert_allclose(hi, -lo) and np.testing.assert_allclose(hi, v.field.renderer.field.bound)
        pose = cameras.look_at((3.0, -2.0, 1.2))
        camera = Camera.of(pose, 0.6, 1.0)
        v.field.show = "opacity"
        whole = v.call(lambda: v.field.render(camera, 16, 16))
        v.crop_on.value, v.crop_lo.value, v.crop_hi.value = True, (-0.5, -0.5, -0.5), (0.5, 0.5, 0.5)
        v.set_crop(v.crop_box())
        cropped = v.call(lambda: v.field.render(camera, 16, 16))
        assert whole.min() > 0.99 and cropped.min() == 0.0 and 0.05 < cropped.mean() < 0.8
        assert v.field.field_crop(*v.crop_box()) == pytest.approx([-0.5] * 3 + [0.5] * 3)
        mesh = v.call(lambda: v.export_mesh(res=24))
        verts = np.array(trimesh_vertices(mesh))
        assert mesh.name == "mesh_0.ply" and len(verts) and np.abs(verts).max() <= 0.5 + 1e-6
    finally:
        v.stop()


def trimesh_vertices(path):
    """The vertex positions (V, 3) of a binary PLY written by ``export.write_ply``."""
    mesh = mi.load_dict({"type": "ply", "filename": str(path)})
    return np.array(mi.traverse(mesh)["vertex_positions"]).reshape(-1, 3)


def test_a_taken_port_is_named():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ValueError, match=f"--port {port} is taken"):
            viewer.check_port(port)


def test_a_scenes_transport_is_the_pages_to_choose(field_run, tmp_path):
    """A scene with the nerf integrator: the page's transport renders what the scene file
    renders with that transport (1e-4)."""
    def scene(transport):
        xml = tmp_path / f"{transport}.xml"
        xml.write_text(f"""<scene version="3.0.0">
  <integrator type="nerf"><string name="checkpoint" value="{field_run / 'checkpoint.npz'}"/>
    <string name="transport" value="{transport}"/><integer name="max_depth" value="2"/></integrator>
  <emitter type="constant"><rgb name="radiance" value="0.8"/></emitter>
  <sensor type="perspective"><sampler type="independent"><integer name="sample_count" value="2"/></sampler></sensor>
</scene>""")
        return xml

    pose = cameras.look_at((3.0, -2.0, 1.2))
    camera = Camera.of(pose, 0.6, 1.0)
    view = fieldview.FieldView(scene("camera"), pose)
    assert view.scene_file and view.transport == "camera"
    frames = {}
    for kind in viewer.TRANSPORTS:
        view.transport = kind
        frames[kind] = view.render(camera, 16, 16)
        np.testing.assert_allclose(frames[kind], fieldview.FieldView(scene(kind), pose).render(camera, 16, 16),
                                   atol=1e-4)
    assert np.abs(frames["path"] - frames["camera"]).mean() > 1e-3
    v = viewer.Viewer(scene("camera"), port=free_port(), max_width=32, out=tmp_path)   # the page's controls
    try:
        v.call(lambda: setattr(v.field, "transport", "path"))
        assert v.field.transport == "path" and v.crop_on is not None
    finally:
        v.stop()
