"""Choice of the Mitsuba/Dr.Jit variant and registration of the plugins for it.

The variant is chosen once per process, in this order: the ``variant`` argument (the
command line's ``--variant``), the ``MI_NERF_VARIANT`` environment variable, a variant
the user already set with ``mi.set_variant``, and finally ``llvm_ad_rgb``. The same code
runs on ``cuda_ad_rgb`` where a GPU exists.
"""
from __future__ import annotations

import importlib
import os

import mitsuba as mi

from ..errors import InputError

DEFAULT_VARIANT = "llvm_ad_rgb"
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
ENV_VARIANT = "MI_NERF_VARIANT"
EXPAND_THRESHOLD = 1 << 25

_registered_for: str | None = None


def use_variant(variant: str | None = None) -> str:
    """Set the Mitsuba variant and register the ``nerf`` integrator and the ``opencv``
    sensor for it; returns it."""
    global _registered_for
    name = variant or os.environ.get(ENV_VARIANT) or mi.variant() or DEFAULT_VARIANT
    if name not in SUPPORTED_VARIANTS:
        raise InputError(
            f"variant {name!r} is not supported (from "
            f"{'--variant' if variant else ENV_VARIANT if os.environ.get(ENV_VARIANT) else 'mi.variant()'}); "
            f"choose one of {', '.join(SUPPORTED_VARIANTS)}")
    if name not in mi.variants():
        raise InputError(f"this Mitsuba build has no variant {name!r}")
    if mi.variant() != name:
        mi.set_variant(name)
    # Gradients of gathers (hash-grid lookups, sample gathers) are scatter-adds. On the
    # LLVM backend the Expand strategy (one copy of the target per thread, no atomics)
    # ran a 16-level hash grid's backward pass 4x faster than the default for tables
    # above the default 2^20-element threshold (docs/benchmarks.md).
    import drjit as dr
    dr.set_expand_threshold(max(dr.expand_threshold(), EXPAND_THRESHOLD))
    if _registered_for != name:
        # The integrator class derives from the variant's own base class, so its module
        # is (re)imported after the variant is set.
        from . import integrator, sensor
        if _registered_for is not None:
            integrator, sensor = importlib.reload(integrator), importlib.reload(sensor)
        mi.register_integrator("nerf", lambda props: integrator.NerfIntegrator(props))
        sensor.register()
        _registered_for = name
    return name
