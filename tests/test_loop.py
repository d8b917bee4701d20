"""Training and evaluation end to end on a tiny Mitsuba-rendered dataset."""
import csv
import json

import numpy as np
import pytest

from conftest import SMALL, TINY_HASH, TINY_TRAINING
from mi_nerf.train import checkpoint, config, rundir
from mi_nerf.apps import evaluate
from mi_nerf.data import images
from mi_nerf import train
from mi_nerf.train import schedule, step

FAST = dict(field="classic", field_options=SMALL, samples=24, batch=256, lr=5e-3, checkpoint_every=20)


@pytest.mark.slow
def test_training_lowers_the_loss_and_evaluates(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    s = train.train(tiny_dataset, run, train.TrainConfig(iters=60, **FAST), progress=False)
    assert s["steps"] == 60
    with open(run / "train_log.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["step"]) for r in rows] == list(range(1, 61))
    loss = np.array([float(r["loss"]) for r in rows])
    assert loss[-10:].mean() < 0.6 * loss[:10].mean()
    assert (run / "loss.png").stat().st_size > 1000
    m = evaluate.evaluate(run, tiny_dataset, split="test", progress=False)
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["views"] == 2 and len(saved["per_view"]) == 2
    assert saved["psnr"] == pytest.approx(np.mean([v["psnr"] for v in saved["per_view"]]))
    assert 0 < m["ssim"] <= 1 and m["seconds_per_view"] > 0
    # A fresh field renders a near-uniform grey; training must beat it clearly.
    assert m["psnr"] > 12.0
    img = images.read_image(run / "eval_test" / "r_0.png")
    assert img.shape == (32, 96, 3)  # ground truth | render | error


@pytest.mark.slow
def test_resume_continues_and_refuses_to_clobber(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    train.train(tiny_dataset, run, train.TrainConfig(iters=20, **FAST), progress=False)
    first = (run / "checkpoint.npz").read_bytes()
    with pytest.raises(FileExistsError, match="already holds a run"):
        train.train(tiny_dataset, run, train.TrainConfig(iters=5, **FAST), progress=False)
    assert (run / "checkpoint.npz").read_bytes() == first
    s = train.train(tiny_dataset, run, train.TrainConfig(iters=30), resume=True, progress=False)
    assert s["steps"] == 30
    meta, arrays = checkpoint.read(run / "checkpoint.npz")
    assert meta["step"] == 30 and int(arrays["adam/rgb.bias/t"]) == 30
    with open(run / "train_log.csv") as f:
        assert [int(r["step"]) for r in csv.DictReader(f)] == list(range(1, 31))
    with pytest.raises(FileNotFoundError, match="cannot resume"):
        train.train(tiny_dataset, tmp_path / "none", resume=True, progress=False)


@pytest.mark.slow
def test_resume_equals_uninterrupted(tiny_dataset, tmp_path):
    """Adam's moments are saved: 10 + 10 steps give the same weights as 20 straight."""
    a, b = tmp_path / "a", tmp_path / "b"
    train.train(tiny_dataset, a, train.TrainConfig(iters=20, **FAST), progress=False)
    train.train(tiny_dataset, b, train.TrainConfig(iters=10, **FAST), progress=False)
    train.train(tiny_dataset, b, train.TrainConfig(iters=20), resume=True, progress=False)
    fa, _, _ = checkpoint.load(a / "checkpoint.npz")
    fb, _, _ = checkpoint.load(b / "checkpoint.npz")
    # Not bit-identical: gradients are summed by atomic scatter-adds in varying order
    # (measured: up to 2.6e-4 after 20 steps). A lost Adam state would show as differences
    # of the order of the step size (5e-3).
    for k in fa.params:
        np.testing.assert_allclose(fa.params[k].numpy(), fb.params[k].numpy(), atol=1e-3)


@pytest.mark.slow
def test_non_finite_loss_stops_and_keeps_the_checkpoint(tiny_dataset, tmp_path, monkeypatch):
    run = tmp_path / "run"
    train.train(tiny_dataset, run, train.TrainConfig(iters=20, **FAST), progress=False)
    good = (run / "checkpoint.npz").read_bytes()
    real = step.volume.render_rays

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        out.rgb = out.rgb * float("nan")
        return out
    monkeypatch.setattr(step.volume, "render_rays", poisoned)
    with pytest.raises(train.TrainingDiverged, match="loss became nan at step 20"):
        train.train(tiny_dataset, run, train.TrainConfig(iters=40), resume=True, progress=False)
    assert (run / "checkpoint.npz").read_bytes() == good


@pytest.mark.slow
def test_interrupted_run_resumes_its_schedule(tiny_dataset, tmp_path, monkeypatch):
    """Killed during step 16 (last checkpoint at 10), resumed: the same run as 20 straight steps."""
    cfg = dict(field="hash", field_options=TINY_HASH, samples=32, batch=256, checkpoint_every=10, iters=20,
               lr=1e-2, lr_end=0.05)
    a, b = tmp_path / "a", tmp_path / "b"
    train.train(tiny_dataset, a, train.TrainConfig(**cfg), progress=False)
    real, calls = schedule.learning_rate, []

    def killed(config, progress):
        calls.append(progress)
        if len(calls) == 16:
            raise KeyboardInterrupt
        return real(config, progress)
    monkeypatch.setattr(step, "learning_rate", killed)  # (the step reads it from its module)
    with pytest.raises(KeyboardInterrupt):
        train.train(tiny_dataset, b, train.TrainConfig(**cfg), progress=False)
    monkeypatch.setattr(step, "learning_rate", real)
    assert checkpoint.read(b / "checkpoint.npz")[0]["step"] == 10
    train.train(tiny_dataset, b, train.TrainConfig(iters=20), resume=True, progress=False)
    lr = {r: [float(x["lr"]) for x in rundir.read_log(r)] for r in (a, b)}
    assert len(lr[b]) == 20
    np.testing.assert_allclose(lr[b], lr[a], rtol=1e-3)
    assert lr[a][0] == pytest.approx(1e-2) and lr[a][-1] == pytest.approx(1e-2 * 0.05 ** (19 / 20), rel=1e-3)
    # The steps drew the same rays (their count follows the samples per ray of the step before).
    placed = {r: [float(x["generated_per_ray"]) for x in rundir.read_log(r)] for r in (a, b)}
    np.testing.assert_allclose(placed[b], placed[a], rtol=0.02)
    fa, _, _ = checkpoint.load(a / "checkpoint.npz")
    fb, _, _ = checkpoint.load(b / "checkpoint.npz")
    for k in fa.params:  # up to the order of atomic gradient sums
        np.testing.assert_allclose(fa.params[k].numpy(), fb.params[k].numpy(), atol=2e-3, err_msg=k)


@pytest.mark.slow
def test_script_is_the_library_loop(tiny_dataset, tmp_path):
    """scripts/train.py (the README's optimisation loop) trains the same field as `train`."""
    import subprocess
    import sys
    from pathlib import Path
    script = Path(__file__).parents[1] / "scripts" / "train.py"
    opts = [f"--field-option={k}={v}" for k, v in TINY_HASH.items()]
    subprocess.run([sys.executable, str(script), str(tiny_dataset), str(tmp_path / "s.npz"), "--steps", "20", *opts],
                   check=True, capture_output=True)
    train.train(tiny_dataset, tmp_path / "lib", train.TrainConfig(field="hash", field_options=TINY_HASH, iters=20),
                progress=False)
    fs, ms, gs = checkpoint.load(tmp_path / "s.npz")
    fl, ml, gl = checkpoint.load(tmp_path / "lib" / "checkpoint.npz")
    assert ms["step"] == ml["step"] == 20 and ms["render"] == ml["render"]
    for k in fl.params:  # up to the order of atomic gradient sums (see test_resume_equals_uninterrupted)
        np.testing.assert_allclose(fs.params[k].numpy(), fl.params[k].numpy(), atol=1e-3)
    np.testing.assert_array_equal(np.array(gs.seen), np.array(gl.seen))


@pytest.mark.slow
def test_bound_sizes_the_field_and_its_grid(tmp_path):
    """A sphere 2.3 units from the origin is learned with bound 3; at 1.5 it lies outside the box."""
    from mi_nerf import data
    from mi_nerf.apps import evaluate
    from mi_nerf.data import groundtruth
    import mitsuba as mi
    xml = tmp_path / "far.xml"
    xml.write_text('<scene version="3.0.0"><integrator type="path"><boolean name="hide_emitters" value="true"/></integrator>'
                   '<emitter type="constant"><rgb name="radiance" value="1"/></emitter>'
                   '<shape type="sphere"><point name="center" x="2.3" y="0" z="0.3"/><float name="radius" value="0.45"/>'
                   '<bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.2, 0.1"/></bsdf></shape></scene>')
    # In the scene's own frame (auto framing would move the box onto the sphere).
    spec = groundtruth.DatasetSpec(scene=str(xml), res=24, train=12, val=0, test=2, spp=4, framing="standard")
    groundtruth.render_dataset(str(xml), tmp_path / "data", spec, progress=False)
    truth = data.load_split(tmp_path / "data", "test")
    assert train.TrainConfig(bound=3.0).new_field().bound == 3.0
    opacity = {}
    for bound in (1.5, 3.0):
        cfg = train.TrainConfig(**TINY_TRAINING, samples=32, bound=bound, iters=300)
        train.train(tmp_path / "data", tmp_path / f"b{bound}", cfg, progress=False)
        # Test view 1 looks from the far side of the origin, the sphere 5.5-6 units away.
        scene = evaluate.nerf_scene(tmp_path / f"b{bound}" / "checkpoint.npz", truth.poses[1], 24, 24,
                                    truth.camera_angle_x, aovs="opacity")
        opacity[bound] = np.array(mi.render(scene))[..., -1][truth.alpha[1] > 0.9].mean()
    assert (truth.alpha[1] > 0.9).sum() >= 4  # the sphere is in view
    # Within 1.5 the field can only fake the sphere with density inside the box, which the
    # other views contradict.
    assert opacity[3.0] > 0.8 and opacity[1.5] < 0.6


@pytest.mark.slow
def test_finest_resolution_follows_the_pixels(tiny_dataset, tmp_path):
    """The hash field's finest level resolves a training pixel at the box centre: 2 * bound *
    focal / distance cells, to the nearest power of two; a new run records it, and an
    explicit one is kept."""
    from mi_nerf.data import cameras
    from mi_nerf import data
    angle = 0.6911112070083618  # lego's camera_angle_x
    pose = np.eye(4)
    pose[:3, 3] = (0.0, -4.0, 0.0)
    for width, expected in ((200, 256), (400, 512), (800, 1024)):
        split = data.Split(images=np.zeros((1, 1, width, 3), np.float32), alpha=np.ones((1, 1, width), np.float32),
                           poses=pose[None], camera_angle_x=angle, files=["x"])
        cells = 3.0 * cameras.focal_length(width, angle) / 4.0  # 417 at 400 wide
        assert config.finest_resolution(split, 1.5) == expected == 2 ** round(np.log2(cells))
    tiny = data.load_split(tiny_dataset, "train")
    options = {k: v for k, v in TINY_HASH.items() if k != "max_resolution"}
    for given, expected in (({}, config.finest_resolution(tiny, 1.5)), ({"max_resolution": 24}, 24)):
        cfg = train.TrainConfig(field="hash", field_options=options | given, samples=32, grid_resolution=8,
                                iters=2, checkpoint_every=10 ** 6)
        train.train(tiny_dataset, tmp_path / f"r{len(given)}", cfg, progress=False, split=tiny)
        saved = rundir.read_config(tmp_path / f"r{len(given)}")["field_options"]
        meta, _ = checkpoint.read(tmp_path / f"r{len(given)}" / "checkpoint.npz")
        assert saved["max_resolution"] == meta["config"]["max_resolution"] == expected


@pytest.mark.slow
def test_resume_with_no_steps_left_says_so(tiny_dataset, tmp_path, capsys):
    from mi_nerf.apps import cli
    run = tmp_path / "run"
    train.train(tiny_dataset, run, train.TrainConfig(iters=20, **FAST), progress=False)
    before = (run / "checkpoint.npz").read_bytes()
    assert cli.main(["train", str(tiny_dataset), str(run), "--resume", "--iters", "10"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "has trained 20 steps already: --iters 10 leaves nothing to do" in err
    assert (run / "checkpoint.npz").read_bytes() == before
