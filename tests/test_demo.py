"""The demo (the main job) on a tiny input: its report, and a second run that reuses it."""
import json

import pytest

from conftest import TINY_TRAINING
from mi_nerf.apps import demo


@pytest.mark.slow
def test_demo_report_and_reuse(tmp_path, monkeypatch):
    monkeypatch.setattr(demo, "TRAIN_VIEWS", 12)
    monkeypatch.setattr(demo, "NOVEL_FRAMES", 3)
    monkeypatch.setattr(demo, "EVAL_VIEWS", 2)
    real = demo.train.TrainConfig

    def small(**kwargs):
        return real(**{**TINY_TRAINING, "samples": 32, **kwargs})
    monkeypatch.setattr(demo.train, "TrainConfig", small)
    s = demo.run_demo(scene="lego", res=24, minutes=0.05, out=tmp_path / "report", cache=tmp_path / "cache",
                      progress=False)
    for name in ("index.html", "summary.json", "metrics.json", "compare_0.png", "compare_1.png", "loss.png",
                 "depth.png", "opacity.png", "novel_views.gif", "novel_views.mp4", "camera_path.json"):
        assert (tmp_path / "report" / name).stat().st_size > 100, name
    assert s["psnr"] == json.loads((tmp_path / "report" / "metrics.json").read_text())["psnr"]
    assert "novel_views.gif" in (tmp_path / "report" / "index.html").read_text()
    # A second run reuses the dataset, the finished training and the evaluation.
    before = (tmp_path / "cache" / "runs" / "lego-24-hash" / "checkpoint.npz").stat().st_mtime
    again = demo.run_demo(scene="lego", res=24, minutes=0.05, out=tmp_path / "report", cache=tmp_path / "cache",
                          progress=False)
    assert (tmp_path / "cache" / "runs" / "lego-24-hash" / "checkpoint.npz").stat().st_mtime == before
    assert again["iterations"] == s["iterations"]
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    with pytest.raises(FileExistsError, match="holds no demo report"):
        demo.run_demo(scene="lego", res=24, out=other, cache=tmp_path / "cache", progress=False)
    assert (other / "notes.txt").read_text() == "keep"


@pytest.mark.slow
def test_demo_on_a_capture(tmp_path, monkeypatch):
    """--data naming a capture: no dataset rendered, the run in the report folder, the
    novel views orbiting the capture's centre, which its cameras surround (its frames show the
    object: not empty)."""
    import captures
    import imageio.v3 as iio
    import numpy as np
    monkeypatch.setattr(demo, "NOVEL_FRAMES", 2)
    real = demo.train.TrainConfig

    def small(**kwargs):
        return real(**{**TINY_TRAINING, "iters": 60, **kwargs})
    monkeypatch.setattr(demo.train, "TrainConfig", small)
    captures.render(tmp_path / "capture")
    captures.write_ngp(tmp_path / "capture")
    s = demo.run_demo(minutes=0.05, out=tmp_path / "report", cache=tmp_path / "capture", progress=False)
    assert (tmp_path / "report" / "run" / "checkpoint.npz").exists()
    assert s["scene"] == "capture" and s["res"] == captures.W
    assert iio.imread(tmp_path / "report" / "novel_views.gif").shape[:2] == (2, captures.H)
    # The path orbits the capture's centre (the box Instant-NGP's offset puts about the object)
    # at the cameras' median distance, level about its up (+Y), looking at it.
    path = demo.camerapath.read(tmp_path / "report" / "camera_path.json")
    split = demo.data.load_split(tmp_path / "capture", "train")
    poses, centre = path.poses, split.frame.points_to_world(np.zeros((1, 3)))[0]
    to_centre = centre - poses[:, :3, 3]
    distance = np.median(np.linalg.norm(split.poses[:, :3, 3] - centre, axis=1))
    np.testing.assert_allclose(np.linalg.norm(to_centre, axis=1), distance, rtol=1e-5)
    np.testing.assert_allclose(np.einsum("ni,ni->n", -poses[:, :3, 2], to_centre / np.linalg.norm(
        to_centre, axis=1, keepdims=True)), 1.0, atol=1e-6)
    np.testing.assert_allclose(poses[:, 1, 3], poses[0, 1, 3], atol=1e-9)   # level: one height in Y
    assert sorted(p.name for p in (tmp_path / "capture").iterdir()) == ["images", "transforms.json"]  # untouched
    # Photos are scored at their own exposure too: the gain fitted on one half helps the other.
    m = json.loads((tmp_path / "report" / "run" / "metrics.json").read_text())
    assert m["psnr_own_exposure"] > m["psnr"] - 1.0 and "psnr_own_exposure" in m["per_view"][0]


def test_demo_on_photos_finds_their_poses_first(tmp_path, monkeypatch):
    """Given photos without poses, the demo's dataset is their capture from ``mi-nerf poses``,
    in OUT/capture, made once and reused."""
    calls = []

    def fake_poses(photos, target, show_progress=True):
        calls.append((photos, target))
        target.mkdir(parents=True)
        (target / "transforms.json").write_text("{}")
        return {"registered": 3, "images": 3}
    monkeypatch.setattr(demo.poses, "run_poses", fake_poses)
    (tmp_path / "photos").mkdir()
    for i in range(3):
        (tmp_path / "photos" / f"p{i}.jpg").write_bytes(b"")
    for _ in range(2):
        found = demo._dataset("lego", None, tmp_path / "photos", tmp_path / "report", False)
        assert found == (tmp_path / "report" / "capture", tmp_path / "report" / "run", "photos", None)
    assert calls == [(tmp_path / "photos", tmp_path / "report" / "capture")]
