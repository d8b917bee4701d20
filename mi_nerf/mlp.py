"""Dense layers on Dr.Jit tensors: the building blocks of the fields' networks.

Activations are ``mi.TensorXf`` of shape (M, F): one row per sample, one column per
feature. A layer is ``act(x @ W + b)`` with ``W`` (F_in, F_out) and ``b`` (1, F_out).

Why tensors: on the 2-core AVX-512 CPU this project is developed on, Dr.Jit's tensor
``@`` ran a 4-layer 256-wide MLP forward+backward at ~130 GFLOP/s in the (M, F) layout,
~110 GFLOP/s in the transposed (F, M) layout, and the cooperative-vector path of
``drjit.nn`` at ~24 GFLOP/s (docs/benchmarks.md).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


def rows(features: list) -> "mi.TensorXf":
    """Stack a list of F ``mi.Float`` arrays of width M into a tensor (M, F)."""
    f_count, m = len(features), dr.width(features[0])
    out = dr.zeros(mi.Float, m * f_count)
    base = dr.arange(mi.UInt32, m) * f_count
    for k, value in enumerate(features):
        dr.scatter(out, value, base + k)
    return mi.TensorXf(out, shape=(m, f_count))


def column(x: "mi.TensorXf", k: int) -> "mi.Float":
    """Column ``k`` of a tensor (M, F) as a ``mi.Float`` of width M."""
    m, f_count = x.shape
    return dr.gather(mi.Float, x.array, dr.arange(mi.UInt32, m) * f_count + k)


def init_dense(rng: np.random.Generator, fan_in: int, fan_out: int, scale: float = 1.0):
    """Weights (fan_in, fan_out) and bias (1, fan_out), uniform in +-scale/sqrt(fan_in).

    This is PyTorch's default initialisation of ``nn.Linear``, which the report's network
    (and the reference NeRF implementation) were trained from.
    """
    bound = scale / np.sqrt(fan_in)
    w = rng.uniform(-bound, bound, (fan_in, fan_out)).astype(np.float32)
    b = rng.uniform(-bound, bound, (1, fan_out)).astype(np.float32)
    return w, b


def relu(x):
    return dr.maximum(x, 0.0)


def sigmoid(x):
    return dr.rcp(1.0 + dr.exp(-x))
