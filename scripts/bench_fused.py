"""Training steps with the hash field's hand-derived backward pass (``fields.fused``) against the
same steps by Dr.Jit's AD of tensor products (the path before it), side by side in one process.

    .venv/bin/python scripts/bench_fused.py RUN DATA [--rays 1024,4096,16384] [--steps 24]

Resumes RUN's checkpoint twice on DATA's training split: one Trainer with the fused operation,
one without (each records its own frozen loss), and runs their steps in turn at each forced ray
count, so that both meet the same speed of this machine (a VM's speed drifts by a third between
runs). After 12 steps of warm-up each, prints per ray count the median wall time of a step and
the gradient samples per second (field evaluations with gradients per second of step), and the
ratio; and the share of CPU time stolen by the hypervisor meanwhile.
"""
import argparse
import contextlib
import statistics
import time

import drjit as dr

import mi_nerf  # noqa: F401
from harness import cpu_ticks, steal_percent, without_fused
from mi_nerf import data, train
from mi_nerf.train import rundir

WARMUP = 12


def timed_step(trainer, k: int, rays: int, on: bool):
    """(seconds, gradient samples) of one step with the fused operation ``on`` or off."""
    with contextlib.nullcontext() if on else without_fused():
        dr.sync_thread()
        t0 = time.perf_counter()
        result = trainer.step(k, 0.9, rays=rays)
        dr.sync_thread()
        return time.perf_counter() - t0, result.evaluated


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run")
    p.add_argument("data")
    p.add_argument("--rays", default="1024,4096,16384")
    p.add_argument("--steps", type=int, default=24)
    args = p.parse_args()
    config = train.load_config(args.run)
    split = data.load_split(args.data, "train", background=config.background, res=config.res)
    rows, ticks0 = [], cpu_ticks()
    for rays in (int(r) for r in args.rays.split(",")):
        trainers = {on: train.Trainer.resume(config, split, rundir.checkpoint_path(args.run)) for on in (True, False)}
        times = {True: [], False: []}
        samples = {True: 0, False: 0}
        for i in range(WARMUP + args.steps):
            for on, (trainer, k) in trainers.items():
                seconds, evaluated = timed_step(trainer, k + i, rays, on)
                if i >= WARMUP:
                    times[on].append(seconds)
                    samples[on] += evaluated
        ms = {on: statistics.median(t) * 1e3 for on, t in times.items()}
        rate = {on: samples[on] / sum(times[on]) / 1e6 for on in times}
        rows.append(f"| {rays} | {ms[False]:.1f} | {ms[True]:.1f} | {rate[False]:.2f} | {rate[True]:.2f} | "
                    f"{rate[True] / rate[False]:.2f}x |")
    print(f"\nsteal: {steal_percent(ticks0, cpu_ticks()):.0f}% of the CPU time\n")
    print("| rays | AD of tensor products: ms a step | fused: ms a step | AD: M gradient samples/s | "
          "fused: M gradient samples/s | ratio |\n|---|---|---|---|---|---|")
    print("\n".join(rows))


if __name__ == "__main__":
    main()
