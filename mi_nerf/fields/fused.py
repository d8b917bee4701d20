"""The hash encoding and the density network as one Dr.Jit custom operation with a hand-derived
backward pass: the hash field's geometry where training differentiates it.

For points u in [0, 1]^3 (M,), the grid's table T and the network's two layers:

    f = enc_T(u)                  (L levels x n features: f_l = sum_c w_c(u) T[i_c(u)])
    h = W0 f + b0,   z = W1 relu(h) + b1                 (z: K outputs per sample)

Forward: f, h and z sample by sample in one kernel (cooperative vectors, as ``mlp.per_sample``),
f kept for the backward pass (M, L n). Backward, given g = dLoss/dz (K, M):

    dh = [h > 0] (W1^T g),   df = W0^T dh                (per sample, h recomputed from f)
    dT[i_c] += w_c df_l                                  (a packet scatter-add per corner)
    dW1 = g relu(h)^T,  db1 = sum_M g,  dW0 = dh f^T,  db0 = sum_M dh   (tensor products)

Why: Dr.Jit's AD of the same expression (tensor products, ``mlp.dense``) sends the network's
activations through memory in column tiles, a product and a launch per tile for each of the six
products; here the per-sample parts (the forward, dh and df with the table's scatter-adds) are one
kernel each and only the two weight gradients remain products (``scripts/bench_fields.py``
compares the two on the field alone, ``scripts/bench_fused.py`` in training steps). The
positions get no gradient (pose refinement differentiates the encoding by its own Jacobian,
``encoding.hash_grid_features``), and the operation runs on the LLVM backend (``applies``): on
CUDA the transposed products need OptiX's training layouts (not measured).
"""
from __future__ import annotations

import drjit as dr
import drjit.nn as nn
import mitsuba as mi

from . import encoding


def applies(u) -> bool:
    """Whether ``density_network`` computes this evaluation: the LLVM backend, positions without
    gradients, and a non-empty batch."""
    return (dr.backend_v(mi.Float) == dr.JitBackend.LLVM and not dr.grad_enabled(u)
            and dr.width(u) > 0)


def density_network(grid, table, w0, b0, w1, b1, u) -> list:
    """The K = W1's rows outputs z (``mi.Float`` (M,) each) of the density network on the hash
    features of u (``mi.Vector3f`` in [0, 1]^3, no gradient) read from ``table`` (flat, the
    grid's parameters); gradients to table, w0 (H, L n), b0 (H, 1), w1 (K, H), b1 (K, 1)
    (``mi.TensorXf``) by the module's backward pass."""
    return list(dr.custom(_DensityNetwork, table, w0, b0, w1, b1, u, _Opaque(grid)))


class _Opaque:
    """An argument that Dr.Jit passes through without traversing it (the grid's description:
    traversed, Dr.Jit would copy it as a differentiable container)."""
    def __init__(self, value):
        self.value = value


class _DensityNetwork(dr.CustomOp):
    def eval(self, table, w0, b0, w1, b1, u, grid):
        self.grid, self.u, self.size = grid.value, u, dr.width(table)
        self.weights = (w0, b0, w1, b1)
        features = encoding.hash_grid_features(self.grid, table, u)
        self.features = _by_sample(features)
        z = list(_matvec(w1, dr.maximum(_matvec(w0, nn.CoopVec(*features), b0), 0.0), b1))
        dr.eval(self.features, z)   # (one kernel: the encoding and the network)
        return z

    def backward(self):
        w0, b0, w1, b1 = self.weights
        g = list(self.grad_out())
        m = dr.width(g[0])
        f = list(dr.gather(mi.ArrayXf, self.features.array, dr.arange(mi.UInt32, m), shape=(self.features.shape[1], m)))
        h = list(_matvec(w0, nn.CoopVec(*f), b0))
        gh = list(nn.matvec(nn.view(w1), nn.CoopVec(*g), transpose=True))
        dh = [dr.select(a > 0.0, b, 0.0) for a, b in zip(h, gh)]
        df = list(nn.matvec(nn.view(w0), nn.CoopVec(*dh), transpose=True))
        relu_h = [dr.maximum(v, 0.0) for v in h]
        d_table = _table_gradient(self.grid, self.u, df, self.size)
        g, relu_h, dh = _by_sample(g), _by_sample(relu_h), _by_sample(dh)
        dr.eval(relu_h, dh, d_table, g)   # (one kernel: the per-sample parts)
        self.set_grad_in("table", d_table)
        self.set_grad_in("w1", dr.matmul(g, relu_h, At=True))
        self.set_grad_in("b1", _column_sums(g))
        self.set_grad_in("w0", dr.matmul(dh, self.features, At=True))
        self.set_grad_in("b0", _column_sums(dh))

    def name(self):
        return "hash encoding and density network"


def _matvec(w, x, b):
    return nn.matvec(nn.view(w), x, nn.view(b.array))


def _by_sample(rows: list) -> "mi.TensorXf":
    """F ``mi.Float`` (M,) as a tensor (M, F), written by one packet scatter (F values a sample):
    separate scatters into one array would each be a kernel (a written array is evaluated before
    the next scatter into it), and a tensor (F, M) from separate rows is another pass (``mlp.stack``)."""
    m = dr.width(rows[0])
    out = dr.empty(mi.Float, len(rows) * m)
    dr.scatter(out, mi.ArrayXf(*rows), dr.arange(mi.UInt32, m))
    return mi.TensorXf(out, shape=(m, len(rows)))


def _column_sums(x) -> "mi.TensorXf":
    """(F, 1): the sums of a tensor (M, F)'s columns."""
    return mi.TensorXf(dr.sum(x, axis=0).array, shape=(x.shape[1], 1))


def _table_gradient(grid, u, df, size: int) -> "mi.Float":
    """dLoss/dT (``size``,): each level's feature gradients df_l scattered to its 8 corners by
    their trilinear weights, n features a packet (the layout the grid gathers)."""
    n = grid.n_features_per_level
    out = dr.zeros(mi.Float, size)
    for level in range(grid.n_levels):
        _, corners = encoding.level_corners(grid, u, level)
        for _, index, wk in corners:
            weight = wk[0] * wk[1] * wk[2]
            values = mi.ArrayXf(*[df[level * n + k] * weight for k in range(n)])
            dr.scatter_reduce(dr.ReduceOp.Add, out, values, index)
    return out
