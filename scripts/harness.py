"""What the benchmark scripts share: the hypervisor's stolen CPU time, turn-taking, the
best time of a few evaluations (``best_seconds``), a run trained and scored by this tree's
command line (``train_and_score``), and the hash field's gradients by Dr.Jit's AD instead of
``fields.fused`` (``without_fused``).

This VM's speed drifts from minute to minute (a hypervisor steals CPU time), so the scripts
that compare configurations let them take turns in blocks of steps, which spreads any drift
over all of them alike (``take_turns``), and report the share of CPU time stolen meanwhile
(``cpu_ticks``, ``steal_percent``). Imported by the scripts beside it (``import harness``).
"""
import contextlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import drjit as dr

ROOT = Path(__file__).resolve().parent.parent


def train_and_score(data, run, options) -> dict:
    """``mi-nerf train DATA RUN OPTIONS`` then ``mi-nerf eval RUN DATA``, each in a fresh process
    of this tree's command line (whatever mi-nerf is on PATH), unless RUN holds its scores
    already; returns them: psnr, ssim, psnr_own_exposure (NaN where not scored), views, steps,
    seconds_per_view (after the first), samples_per_ray."""
    run = Path(run)
    if not (run / "metrics.json").exists():
        cli = [sys.executable, "-m", "mi_nerf.apps.cli"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        subprocess.run([*cli, "train", str(data), str(run), *map(str, options)], check=True, env=env)
        subprocess.run([*cli, "eval", str(run), str(data)], check=True, env=env)
    m = json.loads((run / "metrics.json").read_text())
    last = (run / "train_log.csv").read_text().splitlines()[-1].split(",")
    return {"psnr": m["psnr"], "ssim": m["ssim"], "psnr_own_exposure": m.get("psnr_own_exposure", float("nan")),
            "views": m["views"], "steps": int(last[0]), "seconds_per_view": m["seconds_per_view_after_first"],
            "samples_per_ray": m["samples_per_ray"]}


@contextlib.contextmanager
def without_fused():
    """Inside: the hash field differentiated by Dr.Jit's AD of tensor products, the path before
    ``fields.fused`` (its ``applies`` answers no), for side-by-side timings."""
    from mi_nerf.fields import fused
    applies, fused.applies = fused.applies, lambda u: False
    try:
        yield
    finally:
        fused.applies = applies


def best_seconds(fn, repeat: int = 3) -> float:
    """The least wall time of ``repeat`` calls of ``fn`` after one that compiles, each between
    ``dr.sync_thread()`` calls (so that every kernel it launched has finished)."""
    fn()
    times = []
    for _ in range(repeat):
        dr.sync_thread()
        t0 = time.perf_counter()
        fn()
        dr.sync_thread()
        times.append(time.perf_counter() - t0)
    return min(times)


def cpu_ticks() -> tuple:
    """(busy, stolen) clock ticks of this machine so far (/proc/stat): the share of CPU
    time a hypervisor stole from a timed stretch is stolen / (busy + stolen) of their
    differences (``steal_percent``)."""
    with open("/proc/stat") as f:
        v = [int(x) for x in f.readline().split()[1:]]
    return v[0] + v[1] + v[2], v[7]


def steal_percent(before: tuple, after: tuple) -> float:
    busy, stolen = after[0] - before[0], after[1] - before[1]
    return 100.0 * stolen / max(1, busy + stolen)


def take_turns(step_fns, budget_s: float, block: int = 32) -> list:
    """Run each ``step_fn(k, progress)`` (k its own step count from 0, ``progress`` its elapsed
    step time over ``budget_s``) in turns of ``block`` steps until each has spent ``budget_s``
    seconds in its own steps; returns each one's step count. Only the steps are timed."""
    steps, elapsed = [0] * len(step_fns), [0.0] * len(step_fns)
    while any(e < budget_s for e in elapsed):
        for i, step_fn in enumerate(step_fns):
            for _ in range(block):
                if elapsed[i] >= budget_s:
                    break
                t0 = time.perf_counter()
                step_fn(steps[i], elapsed[i] / budget_s)
                elapsed[i] += time.perf_counter() - t0
                steps[i] += 1
    return steps
