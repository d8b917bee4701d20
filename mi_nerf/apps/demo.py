"""The main job: from nothing to a trained NeRF of a Mitsuba scene, with a report to look at.

``run_demo`` renders the scene's dataset into the cache folder (or reuses it), trains the
hash field for ``minutes`` (or resumes a shorter run, or reuses a finished one), evaluates
a few test views through the nerf integrator, and writes a self-contained report folder::

    index.html                  the headline figures and every picture below
    summary.json                the same figures, machine-readable
    metrics.json                the evaluation (per-view PSNR / SSIM / render time)
    compare_<i>.png             ground truth | render | error for a few test views
    loss.png                    loss and training PSNR against iterations
    depth.png, opacity.png      depth and opacity maps of one novel view
    novel_views.gif, .mp4       novel views along the training cameras' default path, rendered
                                through the integrator (an orbit, or a path through a capture's cameras)
    camera_path.json            that path, in nerfstudio's camera-path format
"""
from __future__ import annotations

import html
import json
import shutil
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

from ..data import camerapath, capture, groundtruth, images, scenes
from .. import data, train
from . import evaluate, poses, video
from ..train import rundir
from ..errors import ExistsError

TRAIN_VIEWS = 100
EVAL_VIEWS = 8
NOVEL_FRAMES, NOVEL_FPS = 36, 12.0  # the report's novel views: 3 s


def run_demo(scene: str = "lego", res: int | None = None, minutes: float = 4.0, out="report", cache="data",
             progress: bool = True) -> dict:
    """The demo of ``scene`` rendered at ``res`` (default 200) into the cache folder, or, where
    ``cache`` is itself a dataset or a capture (a folder with transforms_train.json or
    transforms.json), of that data (at width ``res`` where given), its run in ``out/run``."""
    start = time.perf_counter()
    cache, out = Path(cache), Path(out)
    if out.exists() and any(out.iterdir()) and not (out / "summary.json").exists():
        raise ExistsError(f"{out} is not empty and holds no demo report; choose another --out")
    data_dir, run, name, res = _dataset(scene, res, cache, out, progress)

    log = rundir.read_log(run)
    done = float(log[-1]["seconds"]) if log else 0.0
    remaining = 60.0 * minutes - done
    print(f"[2/4] training the hash field in {run} "
          f"({'reusing the finished run' if remaining <= 1 else f'{remaining / 60:.1f} min to go'})")
    if remaining > 1:
        config = train.TrainConfig(field="hash", minutes=remaining / 60.0, res=res)
        train.train(data_dir, run, config, resume=rundir.checkpoint_path(run).exists(), progress=progress)

    print("[3/4] evaluating the test views through the nerf integrator")
    metrics_file = rundir.metrics_path(run)
    if not metrics_file.exists() or metrics_file.stat().st_mtime < rundir.checkpoint_path(run).stat().st_mtime:
        evaluate.evaluate(run, data_dir, split="test", progress=progress)
    m = json.loads(metrics_file.read_text())

    print(f"[4/4] writing the report into {out}")
    summary, split = _report(run, data_dir, name, m, out, progress)
    summary["demo_seconds"] = time.perf_counter() - start
    images.atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    images.atomic_write_text(out / "index.html", report_html(summary))
    print(f"{name} at {split.width}x{split.height}: test PSNR {summary['psnr']:.2f} dB, SSIM "
          f"{summary['ssim']:.3f} after {summary['train_seconds']:.0f} s of training ({summary['iterations']} steps); "
          f"{summary['render_seconds_per_frame']:.2f} s per frame; report: {out / 'index.html'}")
    return summary


def _report(run: Path, data_dir: Path, name: str, m: dict, out: Path, progress: bool) -> dict:
    """Write the report's pictures into ``out`` (comparisons, loss, maps, turntable); returns
    (the summary, the first test view's split) (``m``: the run's test metrics)."""
    out.mkdir(parents=True, exist_ok=True)
    compares = min(4, m["views"])
    for k in range(compares):
        shutil.copyfile(run / "eval_test" / f"r_{k}.png", out / f"compare_{k}.png")
    shutil.copyfile(run / "loss.png", out / "loss.png")
    shutil.copyfile(rundir.metrics_path(run), out / "metrics.json")
    split = data.load_split(data_dir, "test", limit=1, res=rundir.read_config(run).get("res"))
    maps(run, split, out)
    render_seconds = novel_views(run, data_dir, out, progress)
    last = rundir.read_log(run)[-1]
    summary = {"scene": name, "res": split.width, "psnr": m["psnr"], "ssim": m["ssim"],
               "train_seconds": float(last["seconds"]), "iterations": int(last["step"]),
               "render_seconds_per_frame": render_seconds, "samples_per_ray": m["samples_per_ray"],
               "occupied": m["occupied"], "params": m["params"], "report": str(out),
               "compare_views": compares, "device": device_name()}
    return summary, split


def _dataset(scene: str, res: int | None, cache: Path, out: Path, progress: bool) -> tuple:
    """(data folder, run folder, name, the width to train at or None): the given dataset or
    capture ``cache``, or ``scene``'s dataset rendered at ``res`` (default 200) into it."""
    if data.format_of(cache) is not None:
        print(f"[1/4] dataset {cache} (given)")
        return cache, out / "run", cache.name, res
    if poses.are_photos(cache):  # photos or a video without poses: structure from motion first
        target = out / "capture"
        if capture.find(target) is None:
            print(f"[1/4] poses of {cache} by structure from motion, into {target}")
            s = poses.run_poses(cache, target, show_progress=progress)
            print(f"      {s['registered']} of {s['images']} images registered")
        return target, out / "run", cache.stem, res
    path = scenes.resolve(scene)
    res = res or 200
    data_dir = cache / f"{path.stem}-{res}"
    spp = 128 if res <= 200 else 64
    # The scored views at 8x the samples: 128-spp ground truth is ~35 dB against a clean
    # render, a ceiling a 30 dB figure would feel.
    spec = groundtruth.DatasetSpec(scene=str(path), res=res, train=TRAIN_VIEWS, val=0, test=EVAL_VIEWS,
                                   spp=spp, test_spp=8 * spp)
    print(f"[1/4] dataset {data_dir} ({spec.train} training views at {res}x{res})")
    groundtruth.render_dataset(str(path), data_dir, spec, progress=progress)
    return data_dir, cache / "runs" / f"{path.stem}-{res}-hash", path.stem, None  # (rendered at that size)


def _scene(run: Path, c2w, split, aovs: str = "", intrinsics=None) -> mi.Scene:
    # The integrator renders as the checkpoint was trained (samples, near, far, background).
    return evaluate.nerf_scene(rundir.checkpoint_path(run), c2w, split.width, split.height,
                               split.camera_angle_x, aovs=aovs, intrinsics=intrinsics)


def maps(run: Path, split: data.Split, out: Path) -> None:
    """Depth (near = bright) and opacity maps of the first test view."""
    intrinsics = split.sensor_intrinsics
    scene = _scene(run, split.poses[0], split, aovs="depth,opacity",
                   intrinsics=None if intrinsics is None else intrinsics[0])
    img = np.array(mi.render(scene), dtype=np.float32)
    depth, opacity = img[..., 3], np.clip(img[..., 4], 0, 1)
    valid = opacity > 0.5
    d = images.unpremultiply(depth, opacity)  # expected depth of the rays that hit
    lo, hi = (np.percentile(d[valid], [1, 99]) if valid.any() else (0.0, 1.0))
    shade = np.where(valid, 1.0 - np.clip((d - lo) / max(hi - lo, 1e-6), 0, 1), 0.0)
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib import colormaps
    images.write_png(out / "depth.png", colormaps["magma"](shade)[..., :3] * valid[..., None])
    images.write_png(out / "opacity.png", np.repeat(opacity[..., None], 3, -1))


def novel_views(run: Path, data_dir: Path, out: Path, progress: bool) -> float:
    """Novel views along the training cameras' default path (``camerapath.default_path``: an
    orbit for an object seen all round, else a closed path through the cameras) into
    ``novel_views.gif`` and ``.mp4``, the path itself as ``camera_path.json`` (nerfstudio's
    format: ``mi-nerf render RUN OUT.mp4 --camera-path`` renders it, edited or not); returns
    seconds per frame."""
    train_split = data.load_split(data_dir, "train", res=rundir.read_config(run).get("res"))
    path = camerapath.default_path(train_split, NOVEL_FRAMES, NOVEL_FPS)
    camerapath.write(out / "camera_path.json", path)
    scene, sensor, spp = video.path_scene(run, path)
    frames, seconds = [], []
    for _, img, s in video.render_frames(scene, sensor, path, spp, progress, desc="novel views"):
        frames.append(video.to_uint8(img[..., :3]))
        seconds.append(s)
    video.write_gif(out / "novel_views.gif", frames, path.fps)
    video.write_mp4(out / "novel_views.mp4", frames, path.fps)
    return float(np.median(seconds))


def device_name() -> str:
    """What trained and rendered: the CPU (LLVM backend) or the GPU (CUDA backend)."""
    return "GPU (CUDA)" if mi.variant().startswith("cuda") else "CPU (LLVM)"


def report_html(s: dict) -> str:
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(f'{v:.4g}' if isinstance(v, float) else str(v))}</td></tr>"
                   for k, v in s.items())
    compares = "".join(f'<img src="compare_{k}.png" alt="test view {k}"><br>' for k in range(s["compare_views"]))
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>mi-nerf: {html.escape(s['scene'])}</title>
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}img{{max-width:100%}}td{{padding:2px 12px}}</style></head>
<body><h1>mi-nerf demo: {html.escape(s['scene'])}</h1>
<p>Test PSNR <b>{s['psnr']:.2f} dB</b>, SSIM <b>{s['ssim']:.3f}</b> after {s['train_seconds']:.0f} s of training on this machine's {html.escape(s['device'])}.</p>
<img src="novel_views.gif" alt="novel views"><p><a href="novel_views.mp4">novel_views.mp4</a>, along
<a href="camera_path.json">camera_path.json</a></p>
<h2>Ground truth | render | error (x4)</h2>{compares}
<h2>Depth and opacity</h2><img src="depth.png" alt="depth"> <img src="opacity.png" alt="opacity">
<h2>Training</h2><img src="loss.png" alt="loss and PSNR against iterations">
<h2>Figures</h2><table>{rows}</table><p>Per-view values: <a href="metrics.json">metrics.json</a></p></body></html>
"""
