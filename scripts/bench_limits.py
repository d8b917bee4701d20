"""The machine's limits for a training step's work (issue 37): dense arithmetic and random
access into a hash table, measured with Dr.Jit on this CPU (the LLVM backend, every core).

    python scripts/bench_limits.py [--n 4194304 --log2-table 19 --repeat 5]

- dense: ``mi.TensorXf`` products W (a, b) @ X (b, N), Dr.Jit's tensor ``@`` as the fields use
  it (``fields.mlp.dense``), at the hash field's layer shapes and at 64 x 64: GFLOP/s = 2 a b N / s;
- random access: ``dr.gather`` and ``dr.scatter_reduce`` (Add, in each reduction mode) of N floats at uniformly random
  indices into a table of 2^T floats (the hash table's 2^17 entries x 2 features x 12 levels
  span ~2^22.5 floats; ``--log2-table``): G accesses/s;
- streaming: z = x * y + w over N floats: GB/s (three reads, one write).

Each figure is the best of ``--repeat`` evaluations after one that compiles. Prints a markdown table.
"""
import argparse

import drjit as dr
import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (sets the variant)
from harness import best_seconds

# Dr.Jit's reduction modes for scatter-adds on the LLVM backend: atomics (Direct), a private
# copy of the target per thread reduced at the end (Expand), a reduction within each packet
# before the atomic (Local).
MODES = ("Direct", "Local", "Expand")


def product(a: int, b: int, n: int, repeat: int) -> float:
    """GFLOP/s of W (a, b) @ X (b, n)."""
    rng = np.random.default_rng(0)
    w = mi.TensorXf(rng.normal(size=(a, b)).astype(np.float32))
    x = mi.TensorXf(rng.normal(size=(b, n)).astype(np.float32))
    return 2.0 * a * b * n / best_seconds(lambda: dr.eval(w @ x), repeat) / 1e9


def stored(n: int, scale: float = 1.0):
    """A ``mi.Float`` of n values held in memory (not a literal, which Dr.Jit folds away)."""
    x = mi.Float(dr.arange(mi.UInt32, n) % 1000) * scale
    dr.eval(x)
    return x


def random_access(log2_table: int, n: int, repeat: int, modes) -> list:
    """[gathers, then scatter-adds in each of ``modes`` (``dr.ReduceMode`` names)] per second,
    in G, at uniformly random indices into 2^log2_table floats."""
    size = 1 << log2_table
    rng = mi.PCG32(size=n, initstate=mi.UInt64(dr.arange(mi.UInt32, n)))
    idx = rng.next_uint32_bounded(size)
    table, values = stored(size), stored(n, 1e-3)
    dr.eval(idx)
    rates = [n / best_seconds(lambda: dr.eval(dr.gather(mi.Float, table, idx)), repeat) / 1e9]
    for mode in modes:
        def scatter():
            out = dr.zeros(mi.Float, size)
            dr.scatter_reduce(dr.ReduceOp.Add, out, values, idx, mode=getattr(dr.ReduceMode, mode))
            dr.eval(out)
        rates.append(n / best_seconds(scatter, repeat) / 1e9)
    return rates


def streaming(n: int, repeat: int) -> float:
    x, y, w = (stored(n, v) for v in (1.0, 2.0, 3.0))
    return 16.0 * n / best_seconds(lambda: dr.eval(dr.fma(x, y, w)), repeat) / 1e9


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=1 << 22, help="columns of X, accesses, stream length")
    p.add_argument("--log2-table", type=int, default=19)
    p.add_argument("--repeat", type=int, default=5)
    args = p.parse_args()
    rows = [(f"dense {a}x{b} @ {b}x{args.n}", f"{product(a, b, args.n, args.repeat):.1f} GFLOP/s")
            for a, b in ((32, 24), (8, 32), (64, 25), (64, 64))]
    for log2 in (args.log2_table, 12):
        g, *s = random_access(log2, args.n, args.repeat, MODES)
        rows += [(f"gather, 2^{log2} floats", f"{g:.3f} G/s")]
        rows += [(f"scatter-add ({mode}), 2^{log2} floats", f"{r:.3f} G/s") for mode, r in zip(MODES, s)]
    rows += [(f"stream x * y + w, {args.n} floats", f"{streaming(args.n, args.repeat):.1f} GB/s")]
    print("| operation | rate |\n|---|---|")
    for name, rate in rows:
        print(f"| {name} | {rate} |")


if __name__ == "__main__":
    main()
