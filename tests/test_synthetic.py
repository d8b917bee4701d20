"""Loading a dataset (data.load_split): downscaling, and errors that name the file, frame and key."""
import json

import numpy as np
import pytest

from mi_nerf import data
from mi_nerf.data import images


def test_downscale_box_filters(tiny_dataset):
    full = data.load_split(tiny_dataset, "train", background=(0, 0, 0))
    half = data.load_split(tiny_dataset, "train", background=(0, 0, 0), res=16)
    assert half.images.shape == (8, 16, 16, 3)
    assert half.focal == pytest.approx(full.focal / 2)
    box = full.images.reshape(8, 16, 2, 16, 2, 3).mean(axis=(2, 4))
    np.testing.assert_allclose(half.images, box, atol=2e-6)
    with pytest.raises(ValueError, match="divide"):
        data.load_split(tiny_dataset, "train", res=12)


def _edit(path, fn):
    meta = json.loads(path.read_text())
    fn(meta)
    path.write_text(json.dumps(meta))


def test_missing_key_names_the_file(copy):
    t = copy / "transforms_train.json"
    _edit(t, lambda m: m.pop("camera_angle_x"))
    with pytest.raises(ValueError, match=r"transforms_train.json has no key 'camera_angle_x'"):
        data.load_split(copy, "train")
    _edit(copy / "transforms_val.json", lambda m: m["frames"][0].pop("transform_matrix"))
    with pytest.raises(ValueError, match=r"transforms_val.json: frame 0 has no key 'transform_matrix'"):
        data.load_split(copy, "val")


def test_non_finite_pose_names_the_frame(copy):
    def poison(m):
        m["frames"][2]["transform_matrix"][0][3] = float("nan")
    _edit(copy / "transforms_train.json", poison)
    with pytest.raises(ValueError, match=r"transforms_train.json: frame 2 transform_matrix has NaN"):
        data.load_split(copy, "train")


@pytest.mark.parametrize("bad, message", [
    (lambda f: f.update(transform_matrix=[[0.0] * 4] * 4), r"frame 1 transform_matrix has bottom row"),
    (lambda f: f["transform_matrix"].__setitem__(3, [0.0, 0.0, 0.0, 1.0]) or
     f.update(transform_matrix=[[2 * v for v in row] for row in f["transform_matrix"][:3]] + [[0, 0, 0, 1]]),
     r"frame 1 transform_matrix: its 3x3 block is not a rotation"),
    (lambda f: f.update(transform_matrix=[[-v for v in f["transform_matrix"][0]]] + f["transform_matrix"][1:]),
     r"determinant -1"),
    (lambda f: f.update(file_path=3), r"frame 1 file_path must be a non-empty string, not 3"),
])
def test_malformed_frames_name_the_field(copy, bad, message):
    _edit(copy / "transforms_train.json", lambda m: bad(m["frames"][1]))
    with pytest.raises(ValueError, match=message):
        data.load_split(copy, "train")


def test_missing_and_unreadable_images(copy):
    (copy / "train" / "r_3.png").unlink()
    (copy / "train" / "r_3.exr").unlink()
    with pytest.raises(FileNotFoundError, match=r"frame 3 names './train/r_3'"):
        data.load_split(copy, "train")
    (copy / "val" / "r_0.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"cannot read image .*val/r_0.png"):
        data.load_split(copy, "val")
    (copy / "test" / "r_1.exr").write_bytes(b"truncated")
    with pytest.raises(ValueError, match=r"cannot read EXR image .*test/r_1.exr"):
        data.load_split(copy, "test", prefer_exr=True)


def test_mixed_sizes_and_nan_pixels(copy):
    images.write_png(copy / "train" / "r_5.png", np.ones((16, 16, 4), np.float32))
    with pytest.raises(ValueError, match=r"r_5.png is 16x16, but .*r_0.png is 32x32"):
        data.load_split(copy, "train")
    bad = images.read_image(copy / "test" / "r_0.exr")
    bad[3, 4, 1] = np.inf
    images.write_exr(copy / "test" / "r_0.exr", bad)
    with pytest.raises(ValueError, match=r"test/r_0.exr has NaN or Inf pixels"):
        data.load_split(copy, "test", prefer_exr=True)


def test_missing_or_invalid_transforms(tmp_path, copy):
    with pytest.raises(FileNotFoundError, match="transforms_train.json does not exist"):
        data.load_split(tmp_path, "train")
    (copy / "transforms_train.json").write_text("{ not json")
    with pytest.raises(ValueError, match="transforms_train.json is not valid JSON"):
        data.load_split(copy, "train")
