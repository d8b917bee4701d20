"""Field throughput on this machine: samples per second, forward and forward+backward.

    .venv/bin/python scripts/bench_fields.py

Prints a markdown table (the measurements behind ``fields.mlp``'s choice of layout and
``fields.fused``): the classic and hash fields (the hash field's gradients by ``fields.fused`` and
by Dr.Jit's AD of tensor products), the hash grid alone with the default and the Expand scatter strategy,
a 32-64-16 MLP as tensors in both layouts and as drjit.nn cooperative vectors, and the matmul
rate that bounds the classic field.
Each figure is the best of 3 timed repetitions after one warm-up (so compilation is excluded).
"""

import drjit as dr
import drjit.nn as nn
import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401
from mi_nerf.fields import encoding
from mi_nerf import fields
from harness import best_seconds, without_fused

M = 1 << 17
rng = np.random.default_rng(0)


def points(m=M):
    x = mi.Point3f(rng.uniform(-1, 1, (3, m)).astype(np.float32))
    d = mi.Vector3f(dr.normalize(mi.Vector3f(rng.normal(size=(3, m)).astype(np.float32))))
    dr.eval(x, d)
    return x, d


def field_rates(f, m):
    x, d = points(m)

    def fwd():
        with dr.suspend_grad():
            dr.eval(*f(x, d))

    def fwd_bwd():
        for k in f.params:
            dr.enable_grad(f.params[k])
        s, c = f(x, d)
        loss = dr.sum(s) * 1e-3 + dr.sum(c.x + c.y + c.z)
        dr.eval(loss)
        dr.backward(loss)
        dr.eval([f.params[k].grad for k in f.params])
    return m / best_seconds(fwd), m / best_seconds(fwd_bwd)


def hash_rate(expand: bool):
    old = dr.expand_threshold()
    dr.set_expand_threshold(1 << 25 if expand else 1 << 20)
    g = encoding.hash_grid(16, 2, 17, 16, 1024)
    u = mi.Point3f(rng.uniform(0, 1, (3, M)).astype(np.float32))

    def run():
        data = mi.Float(g.data)
        dr.enable_grad(data)
        g.data = data
        out = g(u)
        dr.backward(dr.sum(sum(out[i] for i in range(len(out)))))
        dr.eval(dr.grad(data))
    r = M / best_seconds(run)
    dr.set_expand_threshold(old)
    return r


def mlp_rates():
    feats = [mi.Float(rng.random(M).astype(np.float32)) for _ in range(32)]
    V0, V1 = (mi.TensorXf(rng.random(s).astype(np.float32)) for s in ((64, 32), (16, 64)))
    W0, W1 = (mi.TensorXf(rng.random(s).astype(np.float32)) for s in ((32, 64), (64, 16)))

    def fm():
        dr.enable_grad(V0, V1)
        h = V1 @ dr.maximum(V0 @ mi.TensorXf(dr.concat(feats), shape=(32, M)), 0)
        dr.backward(dr.sum(h.array))
        dr.eval(V0.grad, V1.grad)

    def mf():
        dr.enable_grad(W0, W1)
        x = dr.zeros(mi.Float, 32 * M)
        idx = dr.arange(mi.UInt32, M) * 32
        for k, f in enumerate(feats):
            dr.scatter(x, f, idx + k)
        h = dr.maximum(mi.TensorXf(x, shape=(M, 32)) @ W0, 0) @ W1
        dr.backward(dr.sum(h.array))
        dr.eval(W0.grad, W1.grad)

    net = nn.pack(nn.Sequential(nn.Linear(-1, 64), nn.ReLU(), nn.Linear(-1, 16)).alloc(mi.TensorXf, 32),
                  layout="training")

    def coop():
        dr.enable_grad(net["weights"])
        out = list(net(nn.CoopVec(*feats)))
        dr.backward(dr.sum(sum(out)))
        dr.eval(dr.grad(net["weights"]))
    return M / best_seconds(fm), M / best_seconds(mf), M / best_seconds(coop)


def matmul_gflops(layout):
    n = 1 << 15
    W = mi.TensorXf(rng.random((256, 256)).astype(np.float32) * 0.01)
    X = mi.TensorXf(rng.random((256, n) if layout == "FM" else (n, 256)).astype(np.float32))

    def run():
        dr.enable_grad(W)
        h = X
        for _ in range(4):
            h = dr.maximum(W @ h if layout == "FM" else h @ W, 0)
        dr.backward(dr.sum(h.array))
        dr.eval(W.grad)
    return 3 * 4 * 2 * n * 256 * 256 / best_seconds(run) / 1e9


if __name__ == "__main__":
    print("| what | forward (M samples/s) | forward+backward (M samples/s) |\n|---|---|---|")
    classic = fields.ClassicField()
    f, fb = field_rates(classic, 1 << 14)
    print(f"| classic field (8x256, L=10/4), {classic.flops_per_sample() / 1e6:.2f} MFLOP/sample forward | {f / 1e6:.3f} | {fb / 1e6:.3f} |")
    hashed = fields.HashField(max_resolution=512)  # as trained on 400x400 views (config.finest_resolution)
    o = hashed.options
    f, fb = field_rates(hashed, M)
    print(f"| hash field ({o['levels']} levels up to {o['max_resolution']}, 2^{o['log2_table']}, "
          f"{o['hidden']} / {o['color_hidden']}x{o['color_layers']} MLPs) | {f / 1e6:.2f} | {fb / 1e6:.2f} |")
    with without_fused():
        f, fb = field_rates(hashed, M)
    print(f"| the same, its gradients by Dr.Jit's AD of tensor products (`fields.fused` off) | {f / 1e6:.2f} | "
          f"{fb / 1e6:.2f} |")
    print(f"| hash grid alone, default scatter (Local) | | {hash_rate(False) / 1e6:.2f} |")
    print(f"| hash grid alone, Expand scatter (used) | | {hash_rate(True) / 1e6:.2f} |")
    fm, mf, coop = mlp_rates()
    print(f"| 32-64-16 MLP, tensors (F, M) layout (used) | | {fm / 1e6:.2f} |")
    print(f"| 32-64-16 MLP, tensors (M, F) layout | | {mf / 1e6:.2f} |")
    print(f"| 32-64-16 MLP, drjit.nn cooperative vectors | | {coop / 1e6:.2f} |")
    print(f"\n4 ReLU layers 256x256, forward+backward: {matmul_gflops('FM'):.0f} GFLOP/s in (F, M) layout, "
          f"{matmul_gflops('MF'):.0f} GFLOP/s in (M, F)")
