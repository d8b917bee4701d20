"""Radiance fields: (position x, unit direction d) -> (density sigma >= 0, colour rgb in [0, 1]).

Every field has ``kind`` (the name used in XML and on the command line), ``config()``
(the hyper-parameters, JSON-serialisable), ``params`` (a dict of named, differentiable
``mi.TensorXf``) and ``__call__(x, d) -> (sigma, rgb)`` on ``mi.Point3f`` / ``mi.Vector3f``
arrays of width M. Densities are per scene unit; colours sRGB.

This module holds the base class; ``fields.make_field(kind, **config)`` builds one:
``classic.ClassicField`` (the report's network) or ``hashgrid.HashField`` (Instant-NGP's).
"""
from __future__ import annotations

import contextlib

import drjit as dr
import mitsuba as mi
import numpy as np

from ..errors import InputError



class Field:
    kind = "?"

    def __init__(self):
        self.params: dict = {}

    def config(self) -> dict:
        raise NotImplementedError

    def __call__(self, x, d):
        raise NotImplementedError

    def density(self, x):
        """sigma (M,) alone, at points ``mi.Point3f`` (what the occupancy grid needs)."""
        return self(x, mi.Vector3f(0.0, 0.0, 1.0))[0]

    # The box [-bound, bound]^3 the field is defined in (the training scenes' box; the hash
    # field sets its own). Placement in a scene and export sample within it.
    bound = 1.5
    # Whether the field reaches beyond its box to infinity (``contraction``: the box is then
    # the inner one, kept as it is; the hash field's option).
    contract = False

    # How colour is made, which decides how ``render.volume`` composites a ray's samples:
    # "joint": ``__call__(x, d)`` gives sigma and rgb per sample together (``ClassicField``);
    # "sample": ``geometry(x) -> (sigma (M,), features)`` for every sample, then
    # ``color(features, d) -> rgb`` only where the sample's weight matters;
    # "deferred": the per-sample ``channels(out)`` of ``geometry`` are composited along each
    # ray, then ``shade(acc, opacity, d)`` runs once per ray (``HashField``'s default).
    shading = "joint"

    @contextlib.contextmanager
    def using(self, params: dict):
        """Evaluate with ``params`` (same names) in place of ``self.params`` inside the block
        (a frozen function's inputs are its own copies of the arrays)."""
        held, self.params = self.params, params
        try:
            yield self
        finally:
            self.params = held

    def set_params(self, values) -> None:
        """Replace parameters by name (for example from an optimiser), checking shapes."""
        for name, value in values.items():
            if name not in self.params:
                raise KeyError(f"{self.kind} field has no parameter {name!r}")
            old = self.params[name]
            if tuple(value.shape) != tuple(old.shape):
                raise InputError(f"parameter {name!r} has shape {tuple(value.shape)}, "
                                 f"the {self.kind} field expects {tuple(old.shape)}")
            self.params[name] = value if isinstance(value, mi.TensorXf) else mi.TensorXf(value)

    def n_params(self) -> int:
        return int(sum(np.prod(p.shape) for p in self.params.values()))

    def _put(self, name, array):
        self.params[name] = mi.TensorXf(array)


def evaluates_per_sample(params: dict, *inputs) -> bool:
    """Whether to evaluate a network sample by sample (``mlp.per_sample``): when nothing in
    the evaluation tracks gradients (no parameter, no input), on the LLVM backend, where it
    is faster than tensor products (``mlp.per_sample``). (On CUDA, cooperative vectors go
    through OptiX and are fastest in half precision; not measured, so the products stay.)"""
    if dr.backend_v(mi.Float) != dr.JitBackend.LLVM:
        return False
    return not tracks_gradients(params, *inputs)


def tracks_gradients(params: dict, *inputs) -> bool:
    """Whether an evaluation with ``params`` at ``inputs`` would record an AD graph."""
    return dr.grad_enabled(inputs) or any(dr.grad_enabled(v) for v in params.values())
