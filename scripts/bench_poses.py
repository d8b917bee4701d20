"""Pose refinement against known pose noise: what ``--refine-poses`` recovers, and its cost.

    .venv/bin/python scripts/bench_poses.py DATA OUT [--degrees 0,0.5,2,5] [--fraction-per-degree 0.01]
        [--minutes 2] [--views 10] [--plain 2] [--set KEY=VALUE,...]

DATA is a NeRF-synthetic-layout dataset (``mi-nerf dataset``). For each rotation in
--degrees, OUT/data_<deg> is DATA with every training pose turned by that many degrees about
a random axis through its centre and moved by fraction-per-degree * deg of its distance from
the centre (seeded; ``poses.perturb``; the images are DATA's, by absolute path), and
OUT/refine_<deg> a run trained on it with ``--refine-poses`` for --minutes (a fresh process
per run is not needed: each run compiles nothing new after the first). Runs without
refinement on the perturbed poses of --plain (and on the exact ones) are the baselines.
Every 100 steps the refined poses are aligned to the true ones (``poses.align``) and their
mean rotation (degrees) and translation (% of the camera distance) errors logged
(OUT/<run>/pose_errors.csv); each run is evaluated on --views test views with test-time
refinement (``mi-nerf eval``'s default) and without (--pose-steps 0). ``--set`` trains every
run with those ``TrainConfig`` settings instead of the defaults (a variant to compare, such as
``pose_rotation_penalty=1``). Writes OUT/poses.md.
"""
import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf import data
from mi_nerf.train import poses
from mi_nerf.train.config import TrainConfig, parse_settings
from mi_nerf.apps.evaluate import evaluate
from mi_nerf.train import train

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("data")
p.add_argument("out")
p.add_argument("--degrees", default="0,0.5,2,5")
p.add_argument("--fraction-per-degree", type=float, default=0.01)
p.add_argument("--minutes", type=float, default=2.0)
p.add_argument("--views", type=int, default=10)
p.add_argument("--plain", default="2", help="rotations (degrees) also trained without refinement")
p.add_argument("--seed", type=int, default=0)
p.add_argument("--warmup", type=float, default=None,
               help="minutes of a discarded run of each kind first (default: --minutes: the same array sizes)")
p.add_argument("--set", default="", metavar="KEY=VALUE,...",
               help="TrainConfig settings of every run (comma-separated; numbers, true, false or none)")
args = p.parse_args()


SETTINGS = parse_settings(args.set)


def config(**kwargs) -> TrainConfig:
    """The defaults with ``--set``'s settings and ``kwargs``."""
    return TrainConfig(**{**SETTINGS, **kwargs})


out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
source = Path(args.data)
truth_split = data.load_split(source, "train")
truth = truth_split.field_poses


def perturbed_dataset(degrees: float) -> Path:
    folder = out / f"data_{degrees:g}"
    folder.mkdir(exist_ok=True)
    noisy = poses.perturb(truth_split.poses, degrees, args.fraction_per_degree * degrees,
                          np.random.default_rng(args.seed))
    data.write_poses(truth_split, noisy, folder / "transforms_train.json")
    for split in ("val", "test"):
        s = data.load_split(source, split, limit=1)
        data.write_poses(s, s.poses, folder / f"transforms_{split}.json")
    return folder


def error(field_poses) -> tuple:
    """(mean rotation error degrees, mean translation error % of the distance) after alignment."""
    aligned = poses.transform(poses.align(field_poses, truth), field_poses)
    r, t = poses.errors(aligned, truth)
    return float(r.mean()), float(100 * np.mean(t / np.linalg.norm(truth[:, :3, 3], axis=1)))


# Kernels compile the first time each array size is met (~40% of a first run's steps at a new
# image size): a discarded run of both kinds first, so that every measured run is warm.
for refine in (True, False):
    if (args.minutes if args.warmup is None else args.warmup) > 0:
        import shutil
        train(source, out / "warmup", config(minutes=args.minutes if args.warmup is None else args.warmup,
                                                refine_poses=refine), progress=False)
        shutil.rmtree(out / "warmup")

rows = []
for degrees in [float(x) for x in args.degrees.split(",")]:
    folder = perturbed_dataset(degrees)
    noisy = data.load_split(folder, "train")
    before = error(noisy.field_poses)
    plain = [float(x) for x in args.plain.split(",") if x] if args.plain else []
    for refine in ([True, False] if degrees in plain or degrees == 0 else [True]):
        name = f"{'refine' if refine else 'plain'}_{degrees:g}"
        run = out / name
        if (run / "metrics.json").exists():
            rows.append(json.loads((run / "summary.json").read_text()))
            continue
        curve, held = [], {}

        def probe(step, trainer, curve=curve, held=held):
            held["trainer"] = trainer
            if step % 100 == 0:
                curve.append((step, *error(trainer.refined_poses())))

        t0 = time.perf_counter()
        s = train(folder, run, config(minutes=args.minutes, refine_poses=refine), progress=False,
                  callback=probe)
        after = error(held["trainer"].refined_poses())
        curve.append((s["steps"], *after))
        with open(run / "pose_errors.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["step", "rotation_deg", "translation_pct"])
            w.writerows(curve)
        aligned = evaluate(run, folder, views=args.views, pose_steps=0, progress=False)["psnr"] if refine else None
        m = evaluate(run, folder, views=args.views, progress=False)
        row = dict(run=name, degrees=degrees, translation_pct=100 * args.fraction_per_degree * degrees,
                   refine=refine, steps=s["steps"], ms_per_step=1000 * s["seconds"] / s["steps"],
                   before_deg=before[0], before_pct=before[1], after_deg=after[0], after_pct=after[1],
                   psnr=m["psnr"], psnr_aligned=aligned, wall_s=time.perf_counter() - t0)
        (run / "summary.json").write_text(json.dumps(row, indent=2))
        rows.append(row)
        print(row, flush=True)

lines = ["| run | noise | steps | ms/step | error before | error after | test PSNR (test-time refined) | "
         "test PSNR (aligned only) |", "|---|---|---|---|---|---|---|---|"]
for r in rows:
    lines.append(f"| {r['run']} | {r['degrees']:g} deg, {r['translation_pct']:g}% | {r['steps']} | "
                 f"{r['ms_per_step']:.0f} | {r['before_deg']:.3f} deg, {r['before_pct']:.3f}% | "
                 f"{r['after_deg']:.3f} deg, {r['after_pct']:.3f}% | {r['psnr']:.2f} | "
                 f"{'' if r['psnr_aligned'] is None else format(r['psnr_aligned'], '.2f')} |")
(out / "poses.md").write_text("\n".join(lines) + "\n")
print("\n".join(lines))

# The error curves of the refined runs against steps.
import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from mi_nerf.data.images import save_figure  # noqa: E402
fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
for r in rows:
    if not r["refine"]:
        continue
    with open(out / r["run"] / "pose_errors.csv") as f:
        c = [list(map(float, row)) for row in list(csv.reader(f))[1:]]
    steps = [0] + [row[0] for row in c]
    ax[0].plot(steps, [r["before_deg"]] + [row[1] for row in c], lw=1, label=f"{r['degrees']:g} deg")
    ax[1].plot(steps, [r["before_pct"]] + [row[2] for row in c], lw=1, label=f"{r['translation_pct']:g}%")
ax[0].set(xlabel="step", ylabel="mean rotation error (degrees)", yscale="log", title="rotation")
ax[1].set(xlabel="step", ylabel="mean translation error (% of distance)", yscale="log", title="translation")
ax[0].legend(), ax[1].legend()
save_figure(fig, out / "pose_errors.png")
