"""Speed against error: train configurations under one wall-clock budget, score them on the way.

``run_bench`` trains each configuration for the same budget, pausing at each time point
(training time only: evaluation is not counted) to render ``views`` test views at
``eval_res`` through the nerf integrator. It writes into ``out``::

    bench.csv            one row per (configuration, time point)
    bench.md             the same as a markdown table
    psnr_vs_time.png     test PSNR against training time, one curve per configuration
    psnr_vs_render.png   final test PSNR against render time per frame, Pareto front marked
    runs/<config>/       each configuration's run folder (checkpoints, logs, metrics)

Peak memory is the largest resident set size of the process seen while a configuration
trained (sampled every 0.2 s): it includes the dataset held in memory and Dr.Jit's cache of
freed allocations (flushed before each configuration).
"""
from __future__ import annotations

import csv
import io
import threading
from pathlib import Path

import drjit as dr

from .. import data, train
from . import evaluate
from ..train import rundir
from ..data.images import atomic_write_text, save_figure
from ..errors import ExistsError, InputError

CONFIGS = {
    "classic": dict(field="classic", encoding="frequency"),        # the report's
    "classic-noenc": dict(field="classic", encoding="none"),       # the report's ablation
    "hash": dict(field="hash"),                                     # 256 bins marched through the grid
    "hash-nogrid": dict(field="hash", occupancy=False, samples=192),
    "hash-s64": dict(field="hash", samples=64),
    "hash-s128": dict(field="hash", samples=128),
    "hash-s192": dict(field="hash", samples=192),
}
DEFAULT_POINTS = (15, 30, 60, 120, 300, 600)
COLUMNS = ("config", "train_seconds", "iterations", "rays_per_s", "samples_per_s", "samples_per_ray",
           "psnr", "ssim", "render_seconds", "peak_memory_mb", "eval_res", "views")


class PeakMemory:
    """Largest VmRSS of this process while the context is open (MiB)."""

    def __enter__(self):
        self.peak, self._stop = 0.0, threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()
        return self

    def _watch(self):
        while not self._stop.is_set():
            self.peak = max(self.peak, rss_mb())
            self._stop.wait(0.2)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, rss_mb())


def rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return 0.0


def run_bench(data_dir, out, configs=None, points=DEFAULT_POINTS, budget_s: float | None = None,
              views: int = 3, eval_res: int = 100, progress: bool = True) -> list:
    out = Path(out)
    names = list(configs or CONFIGS)
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        raise InputError(f"unknown configuration(s) {', '.join(unknown)}; known: {', '.join(CONFIGS)}")
    points = sorted(p for p in points if budget_s is None or p <= budget_s)
    if not points:
        raise InputError("no time point within the budget")
    if (out / "bench.csv").exists():
        raise ExistsError(f"{out} already holds a benchmark (bench.csv); choose another folder")
    split = data.load_split(data_dir, "train")
    rows = []
    for name in names:
        run = out / "runs" / name
        done = 0.0
        dr.flush_malloc_cache()  # so that one configuration's peak memory is not the previous one's cache
        for point in points:
            # One learning-rate schedule over the whole budget, evaluated at each point. (A
            # segment's last step can run past the next point, e.g. compiling a new kernel:
            # that point scores the field as it is.)
            if point > done:
                config = train.TrainConfig(**CONFIGS[name], minutes=(point - done) / 60.0,
                                           checkpoint_every=10 ** 9, schedule_minutes=max(points) / 60.0)
                with PeakMemory() as mem:
                    summary = train.train(data_dir, run, config, resume=done > 0, progress=progress, split=split)
                done = summary["seconds"]
            recent = rundir.read_log(run)[-20:]
            m = evaluate.evaluate(run, data_dir, views=views, res=eval_res, progress=progress)
            rows.append({
                "config": name, "train_seconds": round(done, 1), "iterations": summary["steps"],
                "rays_per_s": round(sum(float(r["rays_per_s"]) for r in recent) / len(recent)),
                "samples_per_s": round(sum(float(r["samples_per_s"]) for r in recent) / len(recent)),
                "samples_per_ray": round(m["samples_per_ray"], 1),
                "psnr": round(m["psnr"], 2), "ssim": round(m["ssim"], 3),
                "render_seconds": round(m["seconds_per_view_after_first"], 3),
                "peak_memory_mb": round(mem.peak), "eval_res": eval_res, "views": m["views"]})
            write_outputs(out, rows)
    return rows


def write_outputs(out: Path, rows: list) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(out / "bench.csv", buf.getvalue())
    atomic_write_text(out / "bench.md", markdown(rows))
    plot(out, rows)


def markdown(rows: list) -> str:
    head = "| " + " | ".join(COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    return head + "".join("| " + " | ".join(str(r[c]) for c in COLUMNS) + " |\n" for r in rows)


def pareto(points: list) -> list:
    """Indices of the points (render seconds, psnr) not beaten on both (faster and better)."""
    keep = []
    for i, (t, p) in enumerate(points):
        if not any((t2 <= t and p2 >= p) and (t2, p2) != (t, p) for t2, p2 in points):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i][0])


def plot_psnr_vs_time(rows: list, path: Path, title: str = "PSNR against training time") -> None:
    """Test PSNR against training time, one curve per ``row["config"]`` (rows with numeric
    ``train_seconds`` and ``psnr``), into ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4))
    for n in dict.fromkeys(r["config"] for r in rows):
        rs = [r for r in rows if r["config"] == n]
        ax.plot([r["train_seconds"] for r in rs], [r["psnr"] for r in rs], marker="o", label=n)
    ax.set(xscale="log", xlabel="training time (s)", ylabel="test PSNR (dB)", title=title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def plot(out: Path, rows: list) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(dict.fromkeys(r["config"] for r in rows))
    plot_psnr_vs_time(rows, out / "psnr_vs_time.png")

    last = [[r for r in rows if r["config"] == n][-1] for n in names]
    pts = [(r["render_seconds"], r["psnr"]) for r in last]
    front = pareto(pts)
    fig, ax = plt.subplots(figsize=(6, 4))
    for r, (t, p) in zip(last, pts):
        ax.scatter(t, p)
        ax.annotate(r["config"], (t, p), fontsize=8, xytext=(3, 3), textcoords="offset points")
    ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], "k--", lw=1, label="Pareto front")
    ax.set(xscale="log", xlabel="render time per frame (s)", ylabel="test PSNR (dB)",
           title="PSNR against render time (end of budget)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, out / "psnr_vs_render.png")
