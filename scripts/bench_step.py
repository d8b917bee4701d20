"""Time of a training step of the hash field, and what each part of it is worth.

    .venv/bin/python scripts/bench_step.py RUN DATA [--steps 300]

Resumes the checkpoint of RUN (a trained lego run: ~1 024 rays and ~27 K samples placed per
step) on DATA's training split and times ``--steps`` steps (after 60 of warm-up, so that
kernels are compiled and frozen functions recorded) in four configurations, each adding one
change to the one before:

- traced: every step traced by Python (no frozen functions), the density pre-pass over every
  placed sample, occupancy updates that evaluate every cell (the code before these changes);
- + frozen: the field's evaluations replayed from recordings (``frozen.FrozenFunction``);
- + pre-pass in two waves (``volume._densities_to_stop``);
- + partial occupancy updates (occupied cells and 1/8 of the empty ones): the defaults.

The configurations take turns in blocks of 32 steps (this VM's speed drifts). Prints the
share of CPU time stolen by the hypervisor meanwhile and a markdown table: median and mean
milliseconds per step (the mean includes the occupancy update every 16 steps) and the kernel
time per step from Dr.Jit's kernel history.
"""
import argparse
import time

import drjit as dr
import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import checkpoint, data, frozen, rundir, train, volume
from mi_nerf.bench import cpu_ticks, steal_percent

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


def use(replay: bool, two_waves: bool, partial: bool):
    """Switch the process-wide parts of a configuration (the grid's is per trainer)."""
    frozen.FrozenFunction.RECORD_AFTER = 2 if replay else 10 ** 9
    volume._densities_to_stop = waves if two_waves else every_density


def trainer(replay: bool, two_waves: bool, partial: bool):
    use(replay, two_waves, partial)
    opt = train.new_optimizer(config)
    fld, meta, grid = checkpoint.load(rundir.checkpoint_path(args.run), kind=config.field, optimizer=opt)
    grid.empty_check = grid.empty_check if partial else 1.0
    return train.Trainer(config, split, fld, opt, grid, samples_per_ray=25.0), meta["step"]


configs = (("traced", (False, False, False)), ("+ frozen", (True, False, False)),
           ("+ pre-pass in two waves", (True, True, False)),
           ("+ partial occupancy updates (defaults)", (True, True, True)))
trainers = {}
for label, flags in configs:   # build and warm up each (compiles kernels, records)
    t, start = trainer(*flags)
    for k in range(start, start + 60):
        t.step(k, 0.5)
    trainers[label] = [t, start + 60, flags]
# Blocks of 32 steps, configurations taking turns: this VM's speed drifts from minute to
# minute, and interleaving spreads the drift over all of them alike.
times = {label: [] for label, _ in configs}
kernels = {label: 0.0 for label, _ in configs}
ticks0 = cpu_ticks()
for block in range(max(1, args.steps // 32)):
    for label, _ in configs:
        t, k, flags = trainers[label]
        use(*flags)
        dr.sync_thread()
        dr.set_flag(dr.JitFlag.KernelHistory, True)
        dr.kernel_history_clear()
        for j in range(32):
            t0 = time.perf_counter()
            t.step(k + j, 0.5)
            times[label].append(time.perf_counter() - t0)
        kernels[label] += sum(h["execution_time"] for h in dr.kernel_history())
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        trainers[label][1] = k + 32
ticks1 = cpu_ticks()

print(f"\nsteal: {steal_percent(ticks0, ticks1):.0f}% of the CPU time")
print("\n| configuration | median ms/step | mean ms/step | kernel ms/step |\n|---|---|---|---|")
for label, _ in configs:
    ms = 1e3 * np.array(times[label])
    print(f"| {label} | {np.median(ms):.1f} | {ms.mean():.1f} | {kernels[label] / len(ms):.1f} |")
