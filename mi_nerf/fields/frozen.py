"""Frozen functions: Dr.Jit's ``dr.freeze``, recorded per set of array widths.

Training calls the same field code on arrays of a few (padded) sizes thousands of times.
Tracing it again each time costs Python time that does not depend on the size, a large share
of a small step. A frozen function records the kernels of one call and replays them.
"""
from __future__ import annotations

import collections
import gc

import drjit as dr


class FrozenFunction:
    """``fn(params, *arrays)`` as a Dr.Jit frozen function (``dr.freeze``) once a set of
    array widths recurs: recorded at its third call with those widths, then replayed, which
    launches the recorded kernels without tracing the Python code again. Widths met once or
    twice are traced
    as usual: early in training every step has new sizes, and a recording costs more than a
    trace. The widths are part of the key because replaying one recording at another width
    (Dr.Jit's kernel size inference) gave wrong densities, then a crash, on these networks.
    Callers pad their arrays to a few sizes (``march.bucket``)."""
    RECORD_AFTER = 2

    def __init__(self, fn):
        self.fn = fn
        self.calls = collections.Counter()
        self.frozen = dr.freeze(fn, state_fn=lambda params, *arrays: widths(arrays), limit=256, warn_after=10_000)

    def __call__(self, params, *arrays):
        key = widths(arrays)
        self.calls[key] += 1
        if self.calls[key] <= self.RECORD_AFTER:
            return self.fn(params, *arrays)
        # No garbage collection inside: one that frees the arrays of unrelated objects (say, a
        # finished Trainer's reference cycles) while a call is recorded makes Dr.Jit abort the
        # process ("Fatal Python error: Aborted" during a recording, seen in the test suite).
        enabled = gc.isenabled()
        gc.disable()
        try:
            return self.frozen(params, *arrays)
        finally:
            if enabled:
                gc.enable()


def widths(arrays) -> tuple:
    """The key of a call: each array's width, a dict's per key (its arrays may differ in width)."""
    return tuple(tuple((k, dr.width(v)) for k, v in sorted(a.items())) if isinstance(a, dict) else dr.width(a)
                 for a in arrays)
