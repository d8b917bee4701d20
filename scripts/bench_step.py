"""Time of a training step of the hash field, and what each part of it is worth.

    .venv/bin/python scripts/bench_step.py RUN DATA [--steps 300]

Resumes the checkpoint of RUN (a trained lego run: ~1 024 rays and ~27 K samples placed per
step) on DATA's training split and times ``--steps`` steps (after 60 of warm-up, so that
kernels are compiled and frozen functions recorded) in four configurations, each adding one
change to the one before:

- traced: every step traced by Python (no frozen functions), the density pre-pass over every
  placed sample, occupancy updates that evaluate every cell (the code before these changes);
- + frozen: the field's evaluations replayed from recordings (``field.frozen``);
- + pre-pass in two waves (``volume._densities_to_stop``);
- + partial occupancy updates (occupied cells and 1/8 of the empty ones): the defaults.

Prints a markdown table: median and mean milliseconds per step (the mean includes the
occupancy update every 16 steps) and the kernel time per step from Dr.Jit's kernel history.
"""
import argparse
import time

import drjit as dr
import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import checkpoint, data, field, rundir, train, volume

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("data")
p.add_argument("--steps", type=int, default=300)
args = p.parse_args()

config = train.load_config(args.run)
split = data.load_split(args.data, "train", background=config.background, res=config.res)
waves = volume._densities_to_stop


def every_density(fld, x, s, stop, first=None):
    return fld.density(x)


def trainer(frozen: bool, two_waves: bool, partial: bool):
    field.frozen.RECORD_AFTER = 2 if frozen else 10 ** 9
    volume._densities_to_stop = waves if two_waves else every_density
    opt = train.new_optimizer(config)
    fld, meta, grid = checkpoint.load(rundir.checkpoint_path(args.run), kind=config.field, optimizer=opt)
    grid.empty_check = grid.empty_check if partial else 1.0
    return train.Trainer(config, split, fld, opt, grid, samples_per_ray=25.0), meta["step"]


rows = []
for label, flags in (("traced", (False, False, False)), ("+ frozen", (True, False, False)),
                     ("+ pre-pass in two waves", (True, True, False)),
                     ("+ partial occupancy updates (defaults)", (True, True, True))):
    t, start = trainer(*flags)
    for k in range(start, start + 60):
        t.step(k, 0.5)
    dr.sync_thread()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    dr.kernel_history_clear()
    times = []
    for k in range(start + 60, start + 60 + args.steps):
        t0 = time.perf_counter()
        t.step(k, 0.5)
        times.append(time.perf_counter() - t0)
    kernels = sum(h["execution_time"] for h in dr.kernel_history()) / args.steps
    dr.set_flag(dr.JitFlag.KernelHistory, False)
    times = 1e3 * np.array(times)
    rows.append((label, np.median(times), times.mean(), kernels))
    print(rows[-1], flush=True)

print("\n| configuration | median ms/step | mean ms/step | kernel ms/step |\n|---|---|---|---|")
for label, med, mean, kern in rows:
    print(f"| {label} | {med:.1f} | {mean:.1f} | {kern:.1f} |")
