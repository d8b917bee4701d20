"""Test PSNR against training time of several ``mi-nerf bench`` results, on one plot.

    .venv/bin/python scripts/plot_bench.py OUT.png LABEL=BENCH_DIR [LABEL=BENCH_DIR ...]

Each BENCH_DIR holds a ``bench.csv`` written by ``mi-nerf bench``; every configuration in it
becomes one curve, labelled "LABEL" (or "LABEL: config" where a CSV has several). This is
how docs/images/psnr_vs_time.png (the README's figure) is made.
"""
import argparse
import csv
from pathlib import Path

import mi_nerf  # noqa: F401
from mi_nerf.images import save_figure

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("out")
p.add_argument("benches", nargs="+", metavar="LABEL=BENCH_DIR")
args = p.parse_args()

import matplotlib  # noqa: E402
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

fig, ax = plt.subplots(figsize=(6, 4))
for spec in args.benches:
    label, _, folder = spec.partition("=")
    if not folder:
        raise SystemExit(f"plot_bench: expected LABEL=BENCH_DIR, got {spec!r}")
    with open(Path(folder) / "bench.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    configs = list(dict.fromkeys(r["config"] for r in rows))
    for config in configs:
        rs = [r for r in rows if r["config"] == config]
        name = label if len(configs) == 1 else f"{label}: {config}"
        ax.plot([float(r["train_seconds"]) for r in rs], [float(r["psnr"]) for r in rs], marker="o", label=name)
ax.set(xscale="log", xlabel="training time (s)", ylabel="test PSNR (dB)",
       title="lego 400x400, 10 test views: PSNR against training time")
ax.grid(alpha=0.3)
ax.legend(fontsize=8)
save_figure(fig, Path(args.out))
print(args.out)
