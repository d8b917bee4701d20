"""Captures (Instant-NGP's and nerfstudio's transforms.json) made by Mitsuba: the loader
recovers the rays Mitsuba rendered with, splits and downscales as documented, normalises
the poses, and names the file, frame and key of every malformed input."""
import json
import shutil

import mitsuba as mi
import numpy as np
import pytest

import captures
from mi_nerf.data import cameras, capture, frame
from mi_nerf.apps import cli
from mi_nerf import data
from mi_nerf.plugins import sensor
from mi_nerf.errors import InputError


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """The capture's JPEGs, once per module, and both layouts beside them."""
    root = tmp_path_factory.mktemp("capture")
    captures.render(root / "ngp")
    captures.write_ngp(root / "ngp")
    shutil.copytree(root / "ngp" / "images", root / "ns" / "images")
    captures.write_nerfstudio(root / "ns")
    return root


def sensor_rays(c2w, u, v):
    """The rays the opencv sensor rendered the frame with, through pixel positions (u, v)."""
    cam = mi.load_dict(sensor.sensor_dict(c2w, captures.W, captures.H, captures.INTRINSICS))
    ray, _ = cam.sample_ray(0.0, 0.0, mi.Point2f(mi.Float(u / captures.W), mi.Float(v / captures.H)),
                            mi.Point2f(0.5))
    return np.array(ray.o, np.float64).T, np.array(ray.d, np.float64).T


def loaded_rays(split, view, u, v):
    o, d = cameras.rays(cameras.flatten_poses(split.poses), cameras.flatten_intrinsics(split.intrinsics),
                        mi.UInt32(np.full(len(u), view, np.uint32)), mi.Point2f(mi.Float(u), mi.Float(v)),
                        split.distorted)
    return np.array(o, np.float64).T, np.array(d, np.float64).T


def grid_to_corners(scale=1.0):
    u, v = np.meshgrid(np.linspace(0, captures.W * scale, 7), np.linspace(0, captures.H * scale, 9))
    return u.ravel(), v.ravel()


@pytest.mark.parametrize("layout", ["ngp", "ns"])
def test_the_loader_recovers_mitsubas_rays(rendered, layout):
    """Every held-in frame's rays, out to the corners, are those Mitsuba rendered: within
    0.5 px (angle times focal length), in the capture's own coordinates."""
    split = data.load_split(rendered / layout, "train")
    truth = captures.poses()
    files = [f.name for f in split.files]
    assert split.images.shape[1:] == (captures.H, captures.W, 3) and np.all(split.alpha == 1.0)
    assert split.distorted and not split.is_pinhole
    u, v = grid_to_corners()
    for view, name in enumerate(files):
        index = int(name[6:10])
        np.testing.assert_allclose(split.poses[view], truth[index], atol=1e-6)
        o, d = loaded_rays(split, view, u, v)
        o_ref, d_ref = sensor_rays(truth[index], u, v)
        angle = np.arccos(np.clip(np.sum(d * d_ref, -1), -1, 1))
        assert np.max(angle) * captures.INTRINSICS[0] < 0.5
        np.testing.assert_allclose(o, o_ref, atol=1e-5)


def test_splits(rendered):
    """Instant-NGP's file (no lists): frames sorted by path, every 8th held out; nerfstudio's:
    its lists, val standing in for test."""
    names = lambda s: [f.name for f in s.files]  # noqa: E731
    assert names(data.load_split(rendered / "ngp", "test")) == ["frame_0000.jpg", "frame_0008.jpg"]
    assert names(data.load_split(rendered / "ngp", "val")) == ["frame_0000.jpg", "frame_0008.jpg"]
    assert len(data.load_split(rendered / "ngp", "train")) == 8
    assert names(data.load_split(rendered / "ns", "test")) == ["frame_0001.jpg", "frame_0005.jpg"]
    assert names(data.load_split(rendered / "ns", "val")) == ["frame_0001.jpg", "frame_0005.jpg"]
    assert names(data.load_split(rendered / "ns" / "transforms.json", "train", limit=2)) == \
        ["frame_0000.jpg", "frame_0002.jpg"]


def test_both_layouts_share_the_frame_and_it_is_normalised(rendered):
    """Up from the cameras onto +Z, the centre where they look (or Instant-NGP's box), the
    cameras at the field's radius: a frame the field's defaults fit."""
    ngp, ns = data.load_split(rendered / "ngp", "train"), data.load_split(rendered / "ns", "train")
    np.testing.assert_allclose(ngp.frame.up, ns.frame.up, atol=1e-9)
    assert np.degrees(np.arccos(ngp.frame.up @ captures.UP)) < 10.0
    # nerfstudio's: the cameras' look-at point, mean distance 4.
    np.testing.assert_allclose(ns.frame.centre, captures.CENTRE + [0, -0.05, 0], atol=1e-6)
    np.testing.assert_allclose(np.mean(np.linalg.norm(ns.field_poses[:, :3, 3], axis=1)), frame.RADIUS, rtol=0.05)
    # Instant-NGP's: its unit cube (1 m about the object at scale 0.5) is the field's box.
    np.testing.assert_allclose(ngp.frame.centre, captures.CENTRE, atol=1e-9)
    assert ngp.frame.scale == pytest.approx(frame.BOX / 1.0)
    for split in (ngp, ns):
        assert split.near < np.min(np.linalg.norm(split.field_poses[:, :3, 3], axis=1)) - 1.0
        assert 0 < split.near < split.far
    # Instant-NGP's says how far the scene reaches (aabb_scale) and where the object is (its
    # cube): bounded, exports crop to the object. nerfstudio's says neither: contracted about
    # the cameras' box.
    assert (ngp.contract, ngp.object_box) == (0.0, frame.BOX)
    eyes = np.abs(ns.field_poses[:, :3, 3]).max()  # (of the training frames; the box is all frames')
    assert max(frame.BOX, eyes) * (1 - 1e-6) <= ns.contract < 1.1 * max(frame.BOX, eyes) and ns.object_box is None


def test_downscaling_follows_the_intrinsics(rendered):
    half = data.load_split(rendered / "ngp", "train", res=captures.W // 2)
    full = data.load_split(rendered / "ngp", "train")
    assert half.images.shape[1:3] == (captures.H // 2, captures.W // 2)
    np.testing.assert_allclose(half.intrinsics[:, :4], full.intrinsics[:, :4] / 2)
    np.testing.assert_allclose(half.intrinsics[:, 4:], full.intrinsics[:, 4:])
    u, v = grid_to_corners()
    _, d_full = loaded_rays(full, 0, u, v)
    _, d_half = loaded_rays(half, 0, u / 2, v / 2)
    np.testing.assert_allclose(d_half, d_full, atol=1e-5)
    np.testing.assert_allclose(half.images[0], full.images[0].reshape(captures.H // 2, 2, captures.W // 2, 2, 3)
                               .mean(axis=(1, 3)), atol=1e-6)


def broken(rendered, tmp_path, edit):
    """A copy of the Instant-NGP capture with ``edit(meta)`` applied to its transforms.json."""
    folder = tmp_path / "broken"
    shutil.copytree(rendered / "ngp", folder)
    meta = json.loads((folder / "transforms.json").read_text())
    edit(meta)
    (folder / "transforms.json").write_text(json.dumps(meta))
    return folder


def _frame(k, **values):
    return lambda m: m["frames"][k].update(values)


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.update(camera_model="OPENCV_FISHEYE"), r"frame 1 camera_model 'OPENCV_FISHEYE' is not supported"),
    (lambda m: m.update(w=100), r"frame 1 w = 100, but its image is 72x128"),
    (_frame(3, h=127), r"frame 3 h = 127, but its image is 72x128"),
    (_frame(2, file_path="images/nope"), r"frame 2 file_path 'images/nope': no such image"),
    (lambda m: m.update(fl_x=0), r"frame 1 fl_x must be a positive number, not 0"),
    (_frame(4, k1=float("nan")), r"frame 4 k1 must be a finite number, not nan"),
    (lambda m: m.update(frames=[]), r"'frames' must be a non-empty list"),
    (lambda m: (m.pop("fl_x"), m.pop("fl_y")), r"frame 1 has no focal length \(fl_x or camera_angle_x\)"),
    (lambda m: m.update(camera_model="PINHOLE"), r"camera_model PINHOLE has no distortion, but k1, k2, p1, p2"),
    (_frame(5, transform_matrix=[[1, 0], [0, 1]]), r"frame 5 transform_matrix has shape \(2, 2\)"),
    (lambda m: m.update(offset=[0, 1]), r"offset must be \[x, y, z\]"),
])
def test_bad_captures_are_named(rendered, tmp_path, edit, message):
    folder = broken(rendered, tmp_path, edit)
    with pytest.raises((InputError, FileNotFoundError), match=rf"{folder / 'transforms.json'}: .*{message}"
                       if "frames'" not in message else message):
        data.load_split(folder, "train")
    # From the command line: one line, exit status 2, no run folder made.
    assert cli.main(["train", str(folder), str(tmp_path / "run"), "--iters", "1"]) == 2
    assert not (tmp_path / "run").exists()


def test_nerfstudio_lists_must_name_frames(rendered, tmp_path):
    folder = tmp_path / "ns"
    shutil.copytree(rendered / "ns", folder)
    meta = json.loads((folder / "transforms.json").read_text())
    meta["test_filenames"] = ["images/frame_0099.jpg"]
    (folder / "transforms.json").write_text(json.dumps(meta))
    with pytest.raises(InputError, match="test_filenames names 'images/frame_0099.jpg', which is no frame"):
        capture.load_split(folder, "test")


@pytest.mark.parametrize("layout", ["ngp", "ns"])
def test_written_poses_read_back_in_the_captures_coordinates(rendered, tmp_path, layout, rng):
    """``data.write_poses`` (refined poses) keeps the file's layout: nerfstudio's
    applied_transform, Instant-NGP's scale and offset, the held-out frames as they were."""
    from mi_nerf.train import poses
    train = data.load_split(rendered / layout, "train")
    moved = poses.perturb(train.poses, 1.0, 0.01, rng)
    out = tmp_path / "transforms.json"
    data.write_poses(train, moved, out)
    again = data.load_split(out, "train")
    np.testing.assert_allclose(again.poses, moved, atol=1e-9)
    np.testing.assert_allclose(again.images, train.images)
    np.testing.assert_allclose(data.load_split(out, "test").poses, data.load_split(rendered / layout, "test").poses,
                               atol=1e-12)
    written = json.loads(out.read_text())
    source = json.loads((rendered / layout / "transforms.json").read_text())
    lists = ("frames", "train_filenames", "val_filenames", "test_filenames")
    assert {k: v for k, v in written.items() if k not in lists} == {k: v for k, v in source.items() if k not in lists}
