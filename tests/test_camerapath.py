"""Camera paths: nerfstudio's JSON read and written as it is, bad files named, and the default
path of a dataset's cameras (an orbit all round; a path through one-sided cameras)."""
import json
import math

import numpy as np
import pytest

from mi_nerf.data import camerapath, cameras
from mi_nerf.data.frame import Frame
from mi_nerf.data.split import Split


def nerfstudio_doc(frames=3):
    """A camera path as nerfstudio's viewer writes it (its keyframes, with their matrix as a
    string, and the settings beside the rendered path)."""
    poses = [cameras.look_at((4 * math.cos(a), 4 * math.sin(a), 1.0)) for a in np.linspace(0, 1, frames)]
    return {
        "default_fov": 50.0, "default_transition_sec": 2.0,
        "keyframes": [{"matrix": str(p.T.ravel().tolist()), "fov": 50.0, "aspect": 640 / 480,
                       "override_transition_enabled": False, "override_transition_sec": None} for p in poses[:2]],
        "camera_type": "perspective", "render_height": 480, "render_width": 640,
        "camera_path": [{"camera_to_world": p.ravel().tolist(), "fov": 50.0 + i, "aspect": 640 / 480}
                        for i, p in enumerate(poses)],
        "fps": 24, "seconds": frames / 24, "smoothness_value": 0.5, "is_cycle": False, "crop": None,
    }, np.stack(poses)


def test_nerfstudios_file_reads_and_writes_back_as_it_was(tmp_path):
    doc, poses = nerfstudio_doc()
    (tmp_path / "in.json").write_text(json.dumps(doc))
    path = camerapath.read(tmp_path / "in.json")
    assert len(path) == 3 and (path.width, path.height, path.fps) == (640, 480, 24.0)
    np.testing.assert_allclose(path.poses, poses, atol=1e-12)
    np.testing.assert_allclose(path.fov, [50.0, 51.0, 52.0])
    # The vertical field of view in degrees: tan(x / 2) = tan(y / 2) * width / height.
    assert math.tan(path.camera_angle_x(1) / 2) == pytest.approx(math.tan(math.radians(51) / 2) * 640 / 480)
    camerapath.write(tmp_path / "out.json", path)
    back = json.loads((tmp_path / "out.json").read_text())
    assert back["keyframes"] == doc["keyframes"] and back["smoothness_value"] == 0.5 and back["crop"] is None
    again = camerapath.read(tmp_path / "out.json")
    np.testing.assert_allclose(again.poses, path.poses)
    assert again.seconds == pytest.approx(doc["seconds"])


def test_frames_per_second_from_seconds_and_a_resized_path():
    doc, _ = nerfstudio_doc(frames=6)
    del doc["fps"]
    doc["seconds"] = 2.0
    path = camerapath.from_json(doc, "p.json")
    assert path.fps == 3.0
    small = path.resized(64)
    assert (small.width, small.height) == (64, 48) and small.camera_angle_x(0) == path.camera_angle_x(0)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(camera_path=[]), "has no frames"),
    (lambda d: d.pop("camera_path"), "no 'camera_path' list"),
    (lambda d: d["camera_path"][1].update(camera_to_world=[1.0] * 15), r"camera_path\[1\].camera_to_world must be 16"),
    (lambda d: d["camera_path"][0].update(camera_to_world=[1.0] * 16), r"camera_path\[0\].camera_to_world is not a"),
    (lambda d: d["camera_path"][2].pop("fov"), r"camera_path\[2\].fov must be"),
    (lambda d: d.pop("render_width"), "'render_width' must be a positive whole number"),
    (lambda d: d.update(render_height=0.5), "'render_height' must be"),
    (lambda d: d.update(camera_type="fisheye"), "camera_type 'fisheye' is not supported"),
    (lambda d: (d.pop("fps"), d.pop("seconds")), "needs a positive 'fps'"),
])
def test_bad_camera_paths_are_named(tmp_path, change, message):
    doc, _ = nerfstudio_doc()
    change(doc)
    (tmp_path / "p.json").write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=f"camera path {tmp_path / 'p.json'}.*{message}|{message}"):
        camerapath.read(tmp_path / "p.json")


def test_missing_and_unreadable_files_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="camera path .*nope.json does not exist"):
        camerapath.read(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ValueError, match="bad.json is not JSON"):
        camerapath.read(tmp_path / "bad.json")


def split_of(poses, frame=Frame.identity(), width=40, height=30, angle=0.8):
    """A split of ``poses`` (world, (N, 4, 4)) without images: what a path needs."""
    n = len(poses)
    return Split(images=np.zeros((n, height, width, 3), np.float32), alpha=np.ones((n, height, width), np.float32),
                 poses=np.asarray(poses), camera_angle_x=angle, frame=frame)


def test_cameras_all_round_give_an_orbit_at_their_distance_and_height(rng):
    """The lego's cameras (random on the upper hemisphere, radius 4) in a scene's own frame:
    the orbit about the field's centre at radius 4, level, looking at the centre; the field of
    view and the size are the cameras'."""
    frame = Frame.from_box([9.0, 2.0, -3.0], [11.0, 4.0, -1.0], up=(0.0, 1.0, 0.0))
    d = rng.normal(size=(60, 3))
    d[:, 2] = np.abs(d[:, 2])
    eyes = 4.0 * d / np.linalg.norm(d, axis=1, keepdims=True)
    split = split_of(frame.poses_to_world(np.stack([cameras.look_at(e) for e in eyes])), frame)
    path = camerapath.default_path(split, frames=8)
    field = frame.poses_to_field(path.poses)
    np.testing.assert_allclose(np.linalg.norm(field[:, :3, 3], axis=1), np.median(np.linalg.norm(eyes, axis=1)),
                               rtol=1e-6)
    np.testing.assert_allclose(field[:, 2, 3], field[0, 2, 3], atol=1e-9)  # level
    np.testing.assert_allclose(np.einsum("ni,ni->n", field[:, :3, 2], field[:, :3, 3]),
                               np.linalg.norm(field[:, :3, 3], axis=1), rtol=1e-6)  # looking at the centre
    assert (path.width, path.height) == (40, 30)
    assert path.camera_angle_x(0) == pytest.approx(0.8)


def test_a_one_sided_capture_gives_a_closed_upright_path_among_its_cameras(rng):
    """Cameras on a 100-degree arc in front of a wall (distances 3-4, heights, aims and rolls
    varying): every frame lies among them, looks as they look, is upright, and the path closes
    smoothly (no jump from the last frame back to the first)."""
    n = 40
    az = np.radians(rng.uniform(-50, 50, n))
    r = rng.uniform(3.0, 4.0, n)
    eyes = np.stack([r * np.cos(az), r * np.sin(az), rng.uniform(0.5, 1.5, n)], 1)
    poses = []
    for e in eyes:
        p = cameras.look_at(e, rng.normal(scale=0.3, size=3))
        roll = np.radians(rng.uniform(-8, 8))  # a hand-held camera is not level
        c, s = math.cos(roll), math.sin(roll)
        p[:3, :2] = p[:3, :2] @ np.array([[c, s], [-s, c]])
        poses.append(p)
    path = camerapath.default_path(split_of(np.stack(poses)), frames=48)
    eye, forward, right = path.poses[:, :3, 3], -path.poses[:, :3, 2], path.poses[:, :3, 0]
    nearest = np.min(np.linalg.norm(eye[:, None] - eyes[None], axis=-1), axis=1)
    assert nearest.max() < 0.8
    path_az = np.degrees(np.arctan2(eye[:, 1], eye[:, 0]))
    assert path_az.min() > -52 and path_az.max() < 52 and path_az.max() - path_az.min() > 60
    to_centre = -eye / np.linalg.norm(eye, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.einsum("ni,ni->n", forward, to_centre))).max() < 15
    np.testing.assert_allclose(right[:, 2], 0.0, atol=1e-9)  # upright
    steps = np.linalg.norm(np.diff(np.concatenate([eye, eye[:1]]), axis=0), axis=1)
    assert steps.max() < 2.5 * np.median(steps)
