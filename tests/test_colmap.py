"""COLMAP models read as they are: a model written by pycolmap in both formats reads to the
poses it was written with and to the same rays as the transforms.json of the same cameras;
each camera model's parameters; unsupported models and missing images named."""
import json

import imageio.v3 as iio
import mitsuba as mi
import numpy as np
import pycolmap
import pytest

import captures
from mi_nerf import data
from mi_nerf.data import cameras, colmap
from mi_nerf.errors import InputError, MissingFileError

W, H = 40, 24
OPENCV = ("OPENCV", [52.0, 51.5, 19.2, 12.7, 0.03, -0.02, 1e-3, -2e-3])


def write_model(folder, poses, camera=OPENCV, fmt="binary", images=True, names=None):
    """A COLMAP model of one camera (model name, parameters) at ``poses`` (OpenGL
    camera-to-world, N x 4 x 4) in ``folder``/sparse/0, and its images in ``folder``/images."""
    names = names or [f"view_{i:03d}.png" for i in range(len(poses))]
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera.create_from_model_name(1, camera[0], 50.0, W, H)
    cam.params = camera[1]
    rec.add_camera_with_trivial_rig(cam)
    for i, (name, c2w) in enumerate(zip(names, poses)):
        opencv = np.array(c2w, np.float64)
        opencv[:3, 1:3] *= -1.0
        w2c = np.linalg.inv(opencv)
        rec.add_image_with_trivial_frame(pycolmap.Image(name=name, camera_id=1, image_id=i + 1),
                                         pycolmap.Rigid3d(w2c[:3]))
    model = folder / "sparse" / "0"
    model.mkdir(parents=True)
    rec.write_binary(str(model)) if fmt == "binary" else rec.write_text(str(model))
    if images:
        (folder / "images").mkdir()
        rng = np.random.default_rng(0)
        for name in names:
            iio.imwrite(folder / "images" / name, rng.integers(0, 255, (H, W, 3), dtype=np.uint8))
    return names


def write_transforms(folder, poses, names, camera=OPENCV):
    """The transforms.json of the same cameras, nerfstudio's layout, beside the same images."""
    fx, fy, cx, cy, k1, k2, p1, p2 = camera[1]
    frames = [{"file_path": f"images/{n}", "transform_matrix": np.asarray(p).tolist()} for n, p in zip(names, poses)]
    meta = {"camera_model": "OPENCV", "fl_x": fx, "fl_y": fy, "cx": cx, "cy": cy, "w": W, "h": H,
            "k1": k1, "k2": k2, "p1": p1, "p2": p2, "frames": frames}
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "transforms.json").write_text(json.dumps(meta))


def rays_of(split, pixels):
    """Field-frame rays of every view through ``pixels`` (continuous positions)."""
    n, m = len(split), len(pixels)
    index = mi.UInt32(np.repeat(np.arange(n), m).astype(np.uint32))
    xy = np.tile(np.asarray(pixels, np.float32), (n, 1))
    o, d = cameras.rays(cameras.flatten_poses(split.field_poses), cameras.flatten_intrinsics(split.intrinsics),
                        index, mi.Point2f(xy[:, 0], xy[:, 1]), distorted=True)
    return np.array(o), np.array(d)


@pytest.mark.parametrize("fmt", ["binary", "text"])
def test_a_model_reads_to_its_poses_and_to_the_rays_of_the_same_transforms(tmp_path, fmt):
    """Both formats: the poses (OpenGL camera-to-world, the capture's own coordinates) are those
    the model was written from, to 1e-9; the intrinsics COLMAP's OPENCV parameters; every
    split's rays equal those of the transforms.json of the same cameras (to 1e-6), and so do
    the field's frame, range and box."""
    poses = captures.poses(12)
    names = write_model(tmp_path / "model", poses, fmt=fmt)
    write_transforms(tmp_path / "json", poses, names)
    (tmp_path / "json" / "images").symlink_to(tmp_path / "model" / "images")
    pixels = [(0.5, 0.5), (20.0, 12.0), (39.5, 23.5), (3.2, 17.9)]
    for split in ("train", "test"):
        a = data.load_split(tmp_path / "model", split)
        b = data.load_split(tmp_path / "json", split)
        held = list(range(0, 12, 8))
        chosen = held if split == "test" else [i for i in range(12) if i not in held]
        np.testing.assert_allclose(a.poses, poses[chosen], atol=1e-9)
        np.testing.assert_allclose(a.intrinsics, np.broadcast_to([52.0, 51.5, 19.2, 12.7, 0.03, -0.02, 0.0, 1e-3, -2e-3],
                                                                  (len(chosen), 9)), atol=1e-12)
        np.testing.assert_allclose(a.frame.matrix, b.frame.matrix, atol=1e-9)
        assert (a.near, a.far, a.bound) == pytest.approx((b.near, b.far, b.bound))
        for x, y in zip(rays_of(a, pixels), rays_of(b, pixels)):
            np.testing.assert_allclose(x, y, atol=1e-6)
        np.testing.assert_array_equal(a.images, b.images)


@pytest.mark.parametrize("camera, row", [
    (("SIMPLE_PINHOLE", [50.0, 20.0, 12.0]), [50, 50, 20, 12, 0, 0, 0, 0, 0]),
    (("PINHOLE", [50.0, 49.0, 20.5, 11.5]), [50, 49, 20.5, 11.5, 0, 0, 0, 0, 0]),
    (("SIMPLE_RADIAL", [50.0, 20.0, 12.0, 0.04]), [50, 50, 20, 12, 0.04, 0, 0, 0, 0]),
    (("RADIAL", [50.0, 20.0, 12.0, 0.04, -0.01]), [50, 50, 20, 12, 0.04, -0.01, 0, 0, 0]),
])
def test_each_camera_model_reads_to_its_intrinsics(tmp_path, camera, row):
    write_model(tmp_path, captures.poses(3), camera=camera, fmt="text")
    split = data.load_split(tmp_path, "train")
    np.testing.assert_allclose(split.intrinsics, np.broadcast_to(row, (len(split), 9)), atol=1e-12)


@pytest.mark.parametrize("model", ["OPENCV_FISHEYE", "FULL_OPENCV"])
def test_an_unsupported_camera_model_is_named(tmp_path, model):
    params = pycolmap.Camera.create_from_model_name(1, model, 50.0, W, H).params
    write_model(tmp_path, captures.poses(3), camera=(model, params))
    with pytest.raises(InputError, match=f"camera model {model}, which is not supported"):
        data.load_split(tmp_path, "train")


def test_missing_images_and_missing_models_are_named(tmp_path):
    names = write_model(tmp_path / "a", captures.poses(3))
    (tmp_path / "a" / "images" / names[1]).unlink()
    with pytest.raises(MissingFileError, match=f"image '{names[1]}' is in the model but not in"):
        data.load_split(tmp_path / "a", "train")
    (tmp_path / "b" / "images").mkdir(parents=True)
    assert colmap.find(tmp_path / "b") is None
    with pytest.raises(MissingFileError, match="holds no COLMAP model"):
        colmap.load_split(tmp_path / "b", "train")


def test_images_the_model_does_not_register_are_left_out(tmp_path):
    """An image file without a pose in the model is no frame (COLMAP registers what it can)."""
    write_model(tmp_path, captures.poses(9))
    iio.imwrite(tmp_path / "images" / "stray.png", np.zeros((H, W, 3), np.uint8))
    train = data.load_split(tmp_path, "train")
    assert len(train) == 7 and all("stray" not in str(f) for f in train.files)


def test_how_many_images_the_model_registers_is_said_and_too_few_refused(tmp_path, capsys):
    """A model of 9 of the folder's 12 images says so once; one of 2 of 30 (one view to train
    on) is refused by name."""
    write_model(tmp_path / "a", captures.poses(9))
    for i in range(3):
        iio.imwrite(tmp_path / "a" / "images" / f"stray{i}.jpg", np.zeros((H, W, 3), np.uint8))
    data.load_split(tmp_path / "a", "train")
    data.load_split(tmp_path / "a", "test")
    err = capsys.readouterr().err
    assert err.count("registers 9 of the 12 images in") == 1, err
    write_model(tmp_path / "b", captures.poses(2))
    for i in range(28):
        iio.imwrite(tmp_path / "b" / "images" / f"stray{i:02d}.png", np.zeros((H, W, 3), np.uint8))
    with pytest.raises(InputError, match=r"sparse.0: the model registers 2 of the 30 images in .* at least 3"):
        data.load_split(tmp_path / "b", "train")


def test_poses_written_back_read_as_a_capture(tmp_path):
    """``data.write_poses`` of a COLMAP split (as ``--refine-poses`` writes RUN/transforms.json):
    a transforms.json with absolute image paths that reads to the poses written."""
    write_model(tmp_path / "model", captures.poses(10))
    split = data.load_split(tmp_path / "model", "train")
    moved = split.poses.copy()
    moved[:, :3, 3] += 0.01
    data.write_poses(split, moved, tmp_path / "run" / "transforms.json")
    again = data.load_split(tmp_path / "run", "train")
    np.testing.assert_allclose(again.poses, moved, atol=1e-9)
    np.testing.assert_array_equal(again.images, split.images)


def test_points_project_where_colmap_projects_them(tmp_path):
    """The conventions, checked against COLMAP itself: 3D points projected by pycolmap through a
    model's images (its OPENCV camera, distortion included) land where this project's camera
    model (``cameras.project``) puts them with the poses and intrinsics read, to 1e-6 px."""
    poses = captures.poses(4)
    write_model(tmp_path, poses)
    parts = data.load_split(tmp_path, "test"), data.load_split(tmp_path, "train")
    rec = pycolmap.Reconstruction(str(tmp_path / "sparse" / "0"))
    by_name = {im.name: im for im in rec.images.values()}
    points = captures.CENTRE + np.random.default_rng(1).uniform(-0.2, 0.2, (20, 3))
    for part in parts:
        for file, c2w, intrinsics in zip(part.files, part.poses, part.intrinsics):
            u, v, depth = cameras.project(intrinsics, c2w, points)
            expected = np.array([by_name[file.name].project_point(p) for p in points])
            assert np.all(depth > 0)
            np.testing.assert_allclose(np.stack([u, v], 1), expected, atol=1e-6)
