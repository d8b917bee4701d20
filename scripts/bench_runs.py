"""Training step time of several runs' configurations, on their checkpoints, side by side.

    .venv/bin/python scripts/bench_runs.py RUN [RUN ...] DATA [--steps 256]

Resumes every run (e.g. 2-minute lego runs with different field options) on DATA's training
split, warms each up for 60 steps (kernels compiled, frozen functions recorded), then times
``--steps`` steps of each, taking turns in blocks of 32 (this VM's speed drifts from minute to
minute, and taking turns spreads the drift over all of them alike). Prints the share of CPU
time stolen meanwhile and a markdown table: median and mean milliseconds per step, kernel
milliseconds per step (Dr.Jit's kernel history; of them in tensor products), and rays and
evaluated samples per step.
"""
import argparse
import time

import drjit as dr
import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import data, train
from mi_nerf.train import rundir
from mi_nerf.apps.bench import cpu_ticks, steal_percent

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("runs", nargs="+", metavar="RUN")
p.add_argument("data")
p.add_argument("--steps", type=int, default=256)
args = p.parse_args()


def trainer(run):
    config = train.load_config(run)
    split = data.load_split(args.data, "train", background=config.background, res=config.res)
    t, start = train.Trainer.resume(config, split, rundir.checkpoint_path(run), samples_per_ray=25.0)
    for k in range(start, start + 60):
        t.step(k, 0.5)
    options = ", ".join(f"{k}={v}" for k, v in config.field_options.items()) or "defaults"
    return [t, start + 60, f"{run} ({options})"]


runs = [trainer(run) for run in args.runs]
stats = [dict(ms=[], kernel=0.0, gemm=0.0, rays=0, evaluated=0) for _ in runs]
ticks0 = cpu_ticks()
for block in range(max(1, args.steps // 32)):
    for (t, k, _), st in zip(runs, stats):
        dr.sync_thread()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history_clear()
        for j in range(32):
            t0 = time.perf_counter()
            r = t.step(k + j, 0.5)
            st["ms"].append(1e3 * (time.perf_counter() - t0))
            st["rays"] += r.rays
            st["evaluated"] += r.evaluated
        history = dr.kernel_history()
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        st["kernel"] += sum(h["execution_time"] for h in history)
        st["gemm"] += sum(h["execution_time"] for h in history if "BatchedGemm" in str(h["type"]))
    for run in runs:
        run[1] += 32
ticks1 = cpu_ticks()
print(f"\nsteal: {steal_percent(ticks0, ticks1):.0f}% of the CPU time")
print("\n| run | median ms/step | mean ms/step | kernel ms/step (products) | rays / evaluated samples per step |")
print("|---|---|---|---|---|")
for (_, _, label), st in zip(runs, stats):
    ms, n = np.array(st["ms"]), len(st["ms"])
    print(f"| {label} | {np.median(ms):.1f} | {ms.mean():.1f} | {st['kernel'] / n:.1f} ({st['gemm'] / n:.1f}) | "
          f"{st['rays'] / n:.0f} / {st['evaluated'] / n:.0f} |")
