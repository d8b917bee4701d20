"""Ground-truth datasets rendered by Mitsuba: poses verified by projection, round trips,
seeds, and folders that are never clobbered."""
import json

import numpy as np
import pytest

from mi_nerf import cameras, data, groundtruth, images

PROBE = (0.35, -0.25, 0.4)  # centre of the bright sphere


@pytest.fixture(scope="module")
def probe_dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("probe")
    xml = folder / "probe.xml"
    xml.write_text(f"""<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="2"/><boolean name="hide_emitters" value="true"/></integrator>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
  <shape type="sphere"><point name="center" value="{', '.join(map(str, PROBE))}"/><float name="radius" value="0.07"/>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.9"/></bsdf></shape>
</scene>""")
    out = folder / "data"
    spec = groundtruth.DatasetSpec(scene=str(xml), res=64, train=4, val=1, test=3, spp=4, seed=3)
    groundtruth.render_dataset(str(xml), out, spec, progress=False)
    return out


def project(c2w, point, width, height, angle):
    """Independent pinhole projection (OpenGL camera: -Z forward, +Y up) to pixel coords."""
    p_cam = np.linalg.inv(c2w) @ np.array([*point, 1.0])
    f = 0.5 * width / np.tan(0.5 * angle)
    return np.array([width / 2 + f * p_cam[0] / -p_cam[2], height / 2 - f * p_cam[1] / -p_cam[2]])


def test_bright_sphere_projects_where_the_pose_says(probe_dataset):
    for split in ("train", "val", "test"):
        meta = json.loads((probe_dataset / f"transforms_{split}.json").read_text())
        for frame in meta["frames"]:
            img = images.read_image(probe_dataset / (frame["file_path"] + ".png"))
            alpha = img[..., 3]
            assert alpha.max() > 0.95, "the probe sphere is visible in every view"
            ys, xs = np.mgrid[0:alpha.shape[0], 0:alpha.shape[1]]
            centroid = np.array([(xs * alpha).sum(), (ys * alpha).sum()]) / alpha.sum() + 0.5
            expected = project(np.array(frame["transform_matrix"]), PROBE, 64, 64, meta["camera_angle_x"])
            assert np.linalg.norm(centroid - expected) < 1.0, (split, frame["file_path"], centroid, expected)


def test_layout_and_round_trip(tiny_dataset):
    for split, count in (("train", 8), ("val", 1), ("test", 2)):
        meta = json.loads((tiny_dataset / f"transforms_{split}.json").read_text())
        assert meta["camera_angle_x"] == pytest.approx(cameras.DEFAULT_CAMERA_ANGLE_X)
        assert [f["file_path"] for f in meta["frames"]] == [f"./{split}/r_{i}" for i in range(count)]
        s = data.load_split(tiny_dataset, split)
        assert s.images.shape == (count, 32, 32, 3) and s.alpha.shape == (count, 32, 32)
        np.testing.assert_allclose(s.poses, [f["transform_matrix"] for f in meta["frames"]])
        assert 0 < s.alpha.mean() < 1
        # Transparent pixels are composited over white.
        assert np.all(s.images[s.alpha == 0] == 1.0)
    spec = groundtruth.DatasetSpec(**json.loads((tiny_dataset / "dataset.json").read_text()))
    expected = groundtruth.poses(spec)
    np.testing.assert_allclose(data.load_split(tiny_dataset, "train").poses, expected["train"])
    test_eyes = data.load_split(tiny_dataset, "test").poses[:, :3, 3]
    np.testing.assert_allclose(np.degrees(np.arcsin(test_eyes[:, 2] / 4.0)), 30.0)
    train_eyes = data.load_split(tiny_dataset, "train").poses[:, :3, 3]
    assert np.all(train_eyes[:, 2] > 0)
    np.testing.assert_allclose(np.linalg.norm(train_eyes, axis=1), 4.0)


def test_exr_matches_png(tiny_dataset):
    png = data.load_split(tiny_dataset, "train")
    exr = data.load_split(tiny_dataset, "train", prefer_exr=True)
    assert all(f.suffix == ".exr" for f in exr.files)
    np.testing.assert_allclose(exr.alpha, png.alpha, atol=1 / 255 + 1e-6)
    # PNG quantises to 8 bits; premultiplied edges with tiny alpha lose more after compositing.
    assert np.abs(exr.images - png.images).max() < 3 / 255
    background = data.load_split(tiny_dataset, "train", background=(0, 0, 0))
    np.testing.assert_array_equal(background.images[background.alpha == 0], 0.0)


def test_same_seed_same_dataset(tmp_path):
    a = groundtruth.DatasetSpec(scene="x", seed=5, train=3, val=2, test=1)
    pa, pb = groundtruth.poses(a), groundtruth.poses(a)
    for split in groundtruth.SPLITS:
        np.testing.assert_array_equal(np.array(pa[split]), np.array(pb[split]))
    other = groundtruth.poses(groundtruth.DatasetSpec(scene="x", seed=6, train=3, val=2, test=1))
    assert not np.allclose(np.array(pa["train"]), np.array(other["train"]))


def test_existing_folder_is_never_clobbered(copy, tmp_path):
    before = (copy / "train" / "r_0.png").read_bytes()
    other = groundtruth.DatasetSpec(scene=str(copy), res=64)
    with pytest.raises(FileExistsError, match="other parameters"):
        groundtruth.render_dataset("lego", copy, groundtruth.DatasetSpec(
            scene=json.loads((copy / "dataset.json").read_text())["scene"], res=64), progress=False)
    assert (copy / "train" / "r_0.png").read_bytes() == before
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not empty"):
        groundtruth.render_dataset("lego", foreign, progress=False)
    assert (foreign / "notes.txt").read_text() == "mine"
    del other


def test_completing_an_interrupted_dataset(copy):
    spec = groundtruth.DatasetSpec(**json.loads((copy / "dataset.json").read_text()))
    (copy / "train" / "r_6.png").unlink()
    kept = (copy / "train" / "r_0.png").read_bytes()
    info = groundtruth.render_dataset("lego", copy, spec, progress=False)
    assert info["rendered"] == 1 and (copy / "train" / "r_6.png").exists()
    assert (copy / "train" / "r_0.png").read_bytes() == kept


def test_unknown_scene():
    with pytest.raises(FileNotFoundError, match="unknown scene 'nope'"):
        groundtruth.render_dataset("nope", "/tmp/never", progress=False)


def test_test_split_renders_at_its_own_spp(tmp_path, monkeypatch):
    """--test-spp: the test views at their own samples per pixel, the others at --spp; the
    manifest records it, and a dataset asked with another test spp is refused."""
    import mitsuba as mi
    real, calls = mi.render, []

    def render(*args, spp=0, **kwargs):
        calls.append(spp)
        return real(*args, spp=spp, **kwargs)
    monkeypatch.setattr(mi, "render", render)
    spec = groundtruth.DatasetSpec(scene="lego", res=8, train=2, val=1, test=2, spp=2, test_spp=16)
    groundtruth.render_dataset("lego", tmp_path / "d", spec, progress=False)
    assert calls == [2, 2, 2, 16, 16]
    assert json.loads((tmp_path / "d" / "dataset.json").read_text())["test_spp"] == 16
    with pytest.raises(FileExistsError, match="test_spp: 16 there, 32 asked"):
        groundtruth.render_dataset("lego", tmp_path / "d", groundtruth.DatasetSpec(
            scene="lego", res=8, train=2, val=1, test=2, spp=2, test_spp=32), progress=False)
    with pytest.raises(ValueError, match="--test-spp must be at least 1"):
        groundtruth.DatasetSpec(scene="lego", test_spp=0).check()
