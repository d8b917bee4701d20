"""Where a training step of the hash field spends its time, phase by phase.

    .venv/bin/python scripts/bench_phases.py RUN DATA [--rays 1024,4096] [--steps 32] [--error-map A]

Resumes the checkpoint of RUN on DATA's training split and runs ``train.Trainer.step`` with
the ray count forced, each of its phases (its ``phase`` hook) between ``dr.sync_thread()``
calls: each phase's wall time, its kernel time from Dr.Jit's kernel history and its
kernel launches. Wall less kernel time is Python: tracing, the frozen functions' bookkeeping,
launches and the syncs that read sizes back. 40 steps of warm-up come first (kernels compiled,
frozen functions recorded). Prints the share of CPU time stolen by the hypervisor meanwhile and
a markdown table per ray count: milliseconds per step; then its ``--top`` costliest kernels, by
type, width and operation count (what names them in Dr.Jit's kernel history).
"""
import argparse
import collections
import time

import drjit as dr

import mi_nerf  # noqa: F401
from harness import cpu_ticks, steal_percent
from mi_nerf import data, train
from mi_nerf.train import rundir

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
p.add_argument("--rays", default="1024,4096")
p.add_argument("--steps", type=int, default=32)
p.add_argument("--top", type=int, default=8)
p.add_argument("--error-map", type=float, default=None, help="the run's steps with this share of rays drawn by "
               "the error map (the map starts uniform at the resume)")
args = p.parse_args()

config = train.load_config(args.run)
if args.error_map is not None:
    config.error_map = args.error_map
split = data.load_split(args.data, "train", background=config.background, res=config.res)


class Phase:
    """Accumulates the wall and kernel time of a ``with`` block into ``totals[name]``, and each
    kernel's time into ``totals[KERNELS]``."""
    def __init__(self, totals, name):
        self.totals, self.name = totals, name

    def __enter__(self):
        dr.sync_thread()
        dr.kernel_history_clear()
        self.t0 = time.perf_counter()

    def __exit__(self, *exc):
        dr.sync_thread()
        wall = time.perf_counter() - self.t0
        history = dr.kernel_history()
        total = self.totals[self.name]
        total[0] += wall
        total[1] += sum(h["execution_time"] for h in history) / 1e3
        total[2] += len(history)
        for h in history:
            self.totals[KERNELS][(self.name, str(h["type"]).split(".")[-1], h["size"],
                                  h.get("operation_count", 0))] += h["execution_time"] / 1e3


def step(t: train.Trainer, k: int, rays: int, totals) -> None:
    """``Trainer.step`` at 90% of the budget with ``rays`` rays, each phase timed."""
    t.step(k, 0.9, rays=rays, phase=lambda name: Phase(totals, name))


KERNELS = "kernels"


def new_totals():
    totals = collections.defaultdict(lambda: [0.0, 0.0, 0])
    totals[KERNELS] = collections.Counter()
    return totals


results = {}
ticks0 = cpu_ticks()
for rays in (int(r) for r in args.rays.split(",")):
    t, k = train.Trainer.resume(config, split, rundir.checkpoint_path(args.run))
    warm = new_totals()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    for k in range(k, k + 40):
        step(t, k, rays, warm)
    totals = new_totals()
    for k in range(k + 1, k + 1 + args.steps):
        step(t, k, rays, totals)
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    results[rays] = totals
print(f"\nsteal: {steal_percent(ticks0, cpu_ticks()):.0f}% of the CPU time")
for rays, totals in results.items():
    n = args.steps
    kernels = totals.pop(KERNELS)
    wall = sum(v[0] for v in totals.values()) * 1e3 / n
    kern = sum(v[1] for v in totals.values()) * 1e3 / n
    print(f"\n{rays} rays: {wall:.1f} ms per step, {kern:.1f} ms of it in kernels\n")
    print("| phase | wall ms | kernel ms | other ms | launches |\n|---|---|---|---|---|")
    for name, (w, kt, launches) in totals.items():
        print(f"| {name} | {w * 1e3 / n:.2f} | {kt * 1e3 / n:.2f} | {(w - kt) * 1e3 / n:.2f} | {launches / n:.0f} |")
    print(f"\nthe {args.top} costliest kernels at {rays} rays\n")
    print("| phase | kernel | width | operations | ms per step |\n|---|---|---|---|---|")
    for (name, kind, width, ops), seconds in kernels.most_common(args.top):
        print(f"| {name} | {kind} | {width} | {ops} | {seconds * 1e3 / n:.2f} |")
