"""Ground-truth datasets rendered by Mitsuba: poses verified by projection, round trips,
seeds, and folders that are never clobbered."""
import json

import numpy as np
import pytest

from mi_nerf.data import cameras, groundtruth, images
from mi_nerf import data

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


def toy_scene(path, place="", sensor='origin="3, -2, 1.5" target="0, 0, 0" up="0, 0, 1"'):
    """A toy (a red block, a blue sphere on it, a grey slab under them; 1.2 x 0.9 x 0.8
    units, about the origin, +Z up) under the extra transform ``place``, lit by a constant
    environment (the same light in every frame), with a sensor (``lookat`` attributes)."""
    def shape(kind, local, rgb):
        return (f'<shape type="{kind}"><transform name="to_world">{local}{place}</transform>'
                f'<bsdf type="diffuse"><rgb name="reflectance" value="{rgb}"/></bsdf></shape>')
    path.write_text(f"""<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="3"/><boolean name="hide_emitters" value="true"/></integrator>
  <emitter type="constant"><rgb name="radiance" value="1"/></emitter>
  <sensor type="perspective"><transform name="to_world"><lookat {sensor}/></transform></sensor>
  {shape("cube", '<scale value="0.6, 0.45, 0.1"/><translate value="0, 0, -0.3"/>', "0.5")}
  {shape("cube", '<scale value="0.25, 0.2, 0.2"/><translate value="-0.2, 0, 0"/>', "0.8, 0.1, 0.1")}
  {shape("sphere", '<scale value="0.2"/><translate value="0.25, 0.1, 0.3"/>', "0.1, 0.2, 0.8")}
</scene>""")
    return path


# The toy at an odd scale and place, Y-up (a rotation taking +Z to +Y).
ODD_PLACE = '<rotate x="1" angle="-90"/><scale value="0.2"/><translate value="10, 3, -2"/>'


@pytest.fixture(scope="module")
def toys(tmp_path_factory):
    """The toy's dataset in its own frame (fitted) and at the odd place (framed by auto)."""
    folder = tmp_path_factory.mktemp("toys")
    out = {}
    odd_sensor = 'origin="11, 3.5, 0" target="10, 3, -2" up="0, 1, 0"'
    for name, place, framing in (("own", "", "fit"), ("odd", ODD_PLACE, None)):
        xml = toy_scene(folder / f"{name}.xml", place, *([odd_sensor] if place else []))
        spec = groundtruth.DatasetSpec(scene=str(xml), res=32, train=6, val=0, test=2, spp=4, framing=framing)
        groundtruth.render_dataset(str(xml), folder / name, spec, progress=False)
        out[name] = folder / name
    return out


def test_a_scene_anywhere_is_framed_by_its_box(toys):
    """At scale 0.2, moved to (10, 3, -2) and Y-up, the toy is seen as in its own frame: the
    same cameras relative to it, the same images, the frame recorded in the transforms."""
    for split in ("train", "test"):
        own, odd = data.load_split(toys["own"], split), data.load_split(toys["odd"], split)
        np.testing.assert_allclose(odd.field_poses, own.field_poses, atol=1e-6)
        assert (odd.near, odd.far) == pytest.approx((own.near, own.far))
        # The silhouettes agree exactly; colours up to the path tracer's noise at 4 spp
        # (its paths part where rounding differs): 0.009 on average.
        assert np.abs(odd.alpha - own.alpha).max() < 1e-3
        assert np.abs(odd.images - own.images).mean() < 0.02
        np.testing.assert_allclose(odd.frame.up, [0, 1, 0], atol=1e-12)
        assert odd.frame.scale == pytest.approx(own.frame.scale / 0.2)
        # The poses are in the scene's own coordinates, about the toy at (10, 3, -2).
        eyes = odd.poses[:, :3, 3]
        np.testing.assert_allclose(np.median(eyes, 0)[[0, 2]], [10.0, -2.0], atol=0.6)
        assert np.all(eyes[:, 1] > 3.0 - 0.2 * 0.4)          # above the toy (up is +Y)
        for view in odd.alpha:
            cols = np.flatnonzero((view > 0.5).any(axis=0))
            assert 0.4 <= (cols.max() - cols.min() + 1) / odd.width <= 0.8
    meta = json.loads((toys["odd"] / "transforms_train.json").read_text())
    assert meta["up"] == pytest.approx([0, 1, 0], abs=1e-12) and meta["near"] < meta["far"]
    lo, hi = np.array(meta["aabb"])
    box_lo, box_hi = np.array([-0.6, -0.45, -0.4]), np.array([0.6, 0.45, 0.45])   # the toy's
    world = [0.2 * np.array([x, z, -y]) + [10, 3, -2] for x in (box_lo[0], box_hi[0])
             for y in (box_lo[1], box_hi[1]) for z in (box_lo[2], box_hi[2])]
    assert np.all(world >= lo) and np.all(world <= hi)


def test_this_projects_scenes_keep_their_frame(tiny_dataset):
    """lego lies inside [-1.5, 1.5]^3 about the origin: its dataset is in the field's frame."""
    split = data.load_split(tiny_dataset, "train")
    assert split.frame.is_identity and (split.near, split.far) == (2.0, 6.0)
    meta = json.loads((tiny_dataset / "transforms_train.json").read_text())
    assert meta["aabb"] == [[-1.5] * 3, [1.5] * 3] and meta["up"] == [0, 0, 1]


@pytest.mark.slow
def test_a_scene_anywhere_trains_as_in_its_own_frame(toys, tmp_path):
    """Trained and scored in the scene's coordinates (evaluation renders the test views'
    world poses through the nerf integrator, which maps them by the checkpoint's frame), the
    odd-placed toy scores as the toy in its own frame."""
    from conftest import TINY_TRAINING
    from mi_nerf.apps import evaluate
    from mi_nerf import train
    psnr = {}
    for name in ("own", "odd"):
        train.train(toys[name], tmp_path / name, train.TrainConfig(**TINY_TRAINING, samples=32, iters=300),
                    progress=False)
        psnr[name] = evaluate.evaluate(tmp_path / name, toys[name], progress=False)["psnr"]
    assert psnr["own"] > 20.0
    assert abs(psnr["odd"] - psnr["own"]) < 0.5, psnr


def test_the_odd_lego_is_framed_as_the_lego():
    """scenes/lego_odd.xml (the lego Y-up, at scale 0.2, at (10, 3, -2)) is framed by its box
    and its sensor's up: the same cameras relative to the bulldozer as the lego's, fitted."""
    import mitsuba as mi
    from mi_nerf.data import scenes
    spec = groundtruth.DatasetSpec(scene="x", train=5, val=0, test=2)
    odd = groundtruth.scene_frame(mi.load_file(str(scenes.resolve("lego_odd"))), spec)
    own = groundtruth.scene_frame(mi.load_file(str(scenes.resolve("lego"))),
                                  groundtruth.DatasetSpec(scene="x", train=5, val=0, test=2, framing="fit"))
    np.testing.assert_allclose(odd[0].up, [0, 1, 0], atol=1e-9)
    assert odd[0].scale == pytest.approx(own[0].scale / 0.2, rel=1e-5)
    assert odd[1] == pytest.approx(0.2 * own[1], rel=1e-5) and odd[2] == pytest.approx(0.2 * own[2], rel=1e-5)
    for split in ("train", "test"):
        a, b = groundtruth.poses(spec, odd[0])[split], groundtruth.poses(spec, own[0])[split]
        np.testing.assert_allclose(odd[0].poses_to_field(a), own[0].poses_to_field(b), atol=1e-5)
