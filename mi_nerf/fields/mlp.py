"""Dense layers on Dr.Jit tensors: the building blocks of the fields' networks.

Activations are ``mi.TensorXf`` of shape (F, M): one row per feature, one column per
sample (the layout of a list of F ``mi.Float`` arrays laid end to end, so building one
is a concatenation and reading a feature back a contiguous slice). A layer is
``act(W @ x + b)`` with ``W`` (F_out, F_in) and ``b`` (F_out, 1), as in PyTorch.

Why tensors, and why this layout: with gradients, Dr.Jit's tensor ``@`` on the LLVM backend
was faster than the cooperative vectors of ``drjit.nn``, and the transposed layout (M, F),
though its products alone are a little faster, needs a scatter to build inputs and a gather
per output, which made the fields' small networks slower overall (``scripts/bench_fields.py``
measures all three).

Without gradients it is the other way round for the hash field's small networks:
``per_sample`` evaluates them with cooperative vectors, sample by sample inside the kernel
that computes their input (rows as lists of ``mi.Float``; ``rows`` and ``row`` read either
form).
"""
from __future__ import annotations

import drjit as dr
import drjit.nn as nn
import mitsuba as mi
import numpy as np


def stack(features: list) -> "mi.TensorXf":
    """Stack a list of F ``mi.Float`` arrays of width M into a tensor (F, M).

    Width-1 entries (constants, such as the degree-0 spherical harmonic) are broadcast.
    """
    m = max(dr.width(f) for f in features)
    rows = [mi.Float(f) if dr.width(f) == m else dr.full(mi.Float, 0.0, m) + f for f in features]
    return mi.TensorXf(dr.concat(rows), shape=(len(features), m))


def row(x, k: int) -> "mi.Float":
    """Feature ``k`` of a tensor (F, M), or of a list of F ``mi.Float``, as a ``mi.Float`` (M,)."""
    return x[k] if isinstance(x, (list, tuple)) else x[k].array


def rows(x) -> list:
    """The F features of a tensor (F, M), or of a list of F ``mi.Float``, as a list."""
    return list(x) if isinstance(x, (list, tuple)) else [x[k].array for k in range(x.shape[0])]


def init_dense(rng: np.random.Generator, fan_in: int, fan_out: int, scale: float = 1.0):
    """Weights (fan_out, fan_in) and bias (fan_out, 1), uniform in +-scale/sqrt(fan_in).

    This is PyTorch's default initialisation of ``nn.Linear``, which the report's network
    (and the reference NeRF implementation) were trained from.
    """
    bound = scale / np.sqrt(fan_in)
    w = rng.uniform(-bound, bound, (fan_out, fan_in)).astype(np.float32)
    b = rng.uniform(-bound, bound, (fan_out, 1)).astype(np.float32)
    return w, b


def dense(params: dict, name: str, x: "mi.TensorXf", **inputs) -> "mi.TensorXf":
    """Layer ``name`` (no activation): ``W x + b`` with ``params[name + ".weight"]`` and
    ``".bias"``. A product with a concatenation, W @ [x, y, ...], is computed as
    W x + W_y y + ...: each extra input ``y=tensor`` has its own block ``".weight_y"``,
    so no activations are copied to concatenate them.
    """
    z = params[f"{name}.weight"] @ x + params[f"{name}.bias"]
    for suffix, y in inputs.items():
        z = z + params[f"{name}.weight_{suffix}"] @ y
    return z


def relu(x):
    return dr.maximum(x, 0.0)


def sigmoid(x):
    return dr.rcp(1.0 + dr.exp(-x))


def per_sample(params: dict, names: list, x: list, **inputs) -> list:
    """Layers ``names`` (a ReLU between two, none after the last) on F_in ``mi.Float`` x of
    width M, evaluated sample by sample with Dr.Jit's cooperative vectors
    (``drjit.nn.matvec``): F_out ``mi.Float`` (M,), for evaluations without gradients.
    Extra inputs ``y=list`` of the first layer have their own weights, as in ``dense``.

    The activations stay in registers, so the network runs in the kernel that computes x
    (the hash encoding) and writes only its outputs, where tensor products send their
    (F, M) activations through memory and launch in tiles of columns. With gradients the
    tensor products are faster (the module docstring): use ``dense`` there.
    """
    h = nn.CoopVec(*x)
    for i, name in enumerate(names):
        if i:
            h = dr.maximum(h, 0.0)
        h = nn.matvec(nn.view(params[f"{name}.weight"]), h, nn.view(params[f"{name}.bias"].array))
        if i == 0:
            for suffix, y in inputs.items():
                h = h + nn.matvec(nn.view(params[f"{name}.weight_{suffix}"]), nn.CoopVec(*y))
    return list(h)
