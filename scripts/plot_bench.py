"""Test PSNR against training time of several ``mi-nerf bench`` results, on one plot.

    .venv/bin/python scripts/plot_bench.py OUT.png LABEL=BENCH_DIR [LABEL=BENCH_DIR ...]

Each BENCH_DIR holds a ``bench.csv`` written by ``mi-nerf bench``; every configuration in it
becomes one curve, labelled "LABEL" (or "LABEL: config" where a CSV has several), drawn by
``bench.plot_psnr_vs_time`` as ``mi-nerf bench`` draws its own. This is how
docs/images/psnr_vs_time.png (the README's figure) is made.
"""
import argparse
import csv
from pathlib import Path

from mi_nerf.apps import bench

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("out")
p.add_argument("benches", nargs="+", metavar="LABEL=BENCH_DIR")
args = p.parse_args()

rows = []
for spec in args.benches:
    label, _, folder = spec.partition("=")
    if not folder:
        raise SystemExit(f"plot_bench: expected LABEL=BENCH_DIR, got {spec!r}")
    with open(Path(folder) / "bench.csv", newline="") as f:
        found = list(csv.DictReader(f))
    configs = list(dict.fromkeys(r["config"] for r in found))
    for r in found:
        name = label if len(configs) == 1 else f"{label}: {r['config']}"
        rows.append(dict(config=name, train_seconds=float(r["train_seconds"]), psnr=float(r["psnr"])))
bench.plot_psnr_vs_time(rows, Path(args.out), title="lego 400x400, 10 test views: PSNR against training time")
print(args.out)
