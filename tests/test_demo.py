"""The demo (the main job) on a tiny input: its report, and a second run that reuses it."""
import json

import pytest

from conftest import TINY_TRAINING
from mi_nerf import demo


@pytest.mark.slow
def test_demo_report_and_reuse(tmp_path, monkeypatch):
    monkeypatch.setattr(demo, "TRAIN_VIEWS", 12)
    monkeypatch.setattr(demo, "TURNTABLE_FRAMES", 3)
    monkeypatch.setattr(demo, "EVAL_VIEWS", 2)
    real = demo.train.TrainConfig

    def small(**kwargs):
        return real(**{**TINY_TRAINING, "samples": 32, **kwargs})
    monkeypatch.setattr(demo.train, "TrainConfig", small)
    s = demo.run_demo(scene="lego", res=24, minutes=0.05, out=tmp_path / "report", cache=tmp_path / "cache",
                      progress=False)
    for name in ("index.html", "summary.json", "metrics.json", "compare_0.png", "compare_1.png", "loss.png",
                 "depth.png", "opacity.png", "turntable.gif"):
        assert (tmp_path / "report" / name).stat().st_size > 100, name
    assert s["psnr"] == json.loads((tmp_path / "report" / "metrics.json").read_text())["psnr"]
    assert "turntable.gif" in (tmp_path / "report" / "index.html").read_text()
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
