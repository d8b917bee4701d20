"""mi-nerf bench on tiny inputs, and the Pareto front."""
import csv
import pytest

from conftest import TINY_TRAINING
from mi_nerf.apps import bench


def test_pareto_front():
    pts = [(1.0, 20.0), (2.0, 25.0), (3.0, 24.0), (0.5, 18.0), (2.0, 22.0)]
    assert bench.pareto(pts) == [3, 0, 1]


def test_bench_scores_a_point_the_last_step_ran_past(tiny_dataset, tmp_path, monkeypatch):
    """A training segment whose last step ends after the next time point: that point is
    scored as the field is, without training a negative time."""
    calls = []

    def fake_train(data_dir, run, config, **kwargs):
        calls.append(config.minutes * 60.0)
        return {"seconds": 2.5, "steps": 7}  # the segment for point 1 s ran to 2.5 s

    monkeypatch.setattr(bench, "CONFIGS", {"hash": dict(field="hash")})
    monkeypatch.setattr(bench.train, "train", fake_train)
    monkeypatch.setattr(bench.rundir, "read_log", lambda run: [{"rays_per_s": "1", "samples_per_s": "2"}])
    monkeypatch.setattr(bench.evaluate, "evaluate", lambda *a, **k: {
        "samples_per_ray": 1.0, "psnr": 20.0, "ssim": 0.5, "seconds_per_view_after_first": 0.1, "views": 1})
    monkeypatch.setattr(bench, "write_outputs", lambda out, rows: None)
    rows = bench.run_bench(tiny_dataset, tmp_path / "b", points=(1, 2, 4), views=1, eval_res=16, progress=False)
    assert calls == pytest.approx([1.0, 1.5])  # 0 -> 1 s, (2 s passed), 2.5 -> 4 s
    assert [r["train_seconds"] for r in rows] == [2.5, 2.5, 2.5]


@pytest.mark.slow
def test_bench_writes_table_and_plots(tiny_dataset, tmp_path, monkeypatch):
    hash_ = {k: v for k, v in TINY_TRAINING.items() if k != "checkpoint_every"}  # bench sets its own
    small = {"hash": dict(hash_, samples=32),
             "classic-noenc": dict(field="classic", encoding="none", samples=8, batch=128,
                                   field_options=dict(width=16, depth=2, view_width=8))}
    monkeypatch.setattr(bench, "CONFIGS", small)
    rows = bench.run_bench(tiny_dataset, tmp_path / "b", points=(1, 2), views=1, eval_res=16, progress=False)
    assert [(r["config"], r["train_seconds"] >= p) for r, p in zip(rows, (1, 2, 1, 2))] == \
        [("hash", True), ("hash", True), ("classic-noenc", True), ("classic-noenc", True)]
    with open(tmp_path / "b" / "bench.csv") as f:
        saved = list(csv.DictReader(f))
    assert len(saved) == 4 and set(saved[0]) == set(bench.COLUMNS)
    assert float(saved[1]["train_seconds"]) >= float(saved[0]["train_seconds"])
    assert all(0 < float(r["peak_memory_mb"]) < 8000 and float(r["psnr"]) > 5 for r in saved)
    assert (tmp_path / "b" / "bench.md").read_text().count("\n") == 6
    for png in ("psnr_vs_time.png", "psnr_vs_render.png"):
        assert (tmp_path / "b" / png).stat().st_size > 1000
    with pytest.raises(FileExistsError, match="already holds a benchmark"):
        bench.run_bench(tiny_dataset, tmp_path / "b", points=(1,), progress=False)
    with pytest.raises(ValueError, match="unknown configuration"):
        bench.run_bench(tiny_dataset, tmp_path / "c", configs=["nope"], progress=False)


