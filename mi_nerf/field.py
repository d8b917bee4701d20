"""Radiance fields: (position x, unit direction d) -> (density sigma >= 0, colour rgb in [0, 1]).

Every field has ``kind`` (the name used in XML and on the command line), ``config()``
(the hyper-parameters, JSON-serialisable), ``params`` (a dict of named, differentiable
``mi.TensorXf``) and ``__call__(x, d) -> (sigma, rgb)`` on ``mi.Point3f`` / ``mi.Vector3f``
arrays of width M. Densities are per scene unit; colours sRGB.

``make_field(kind, **config)`` builds one; ``ClassicField`` is the report's network.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import encoding, mlp


class Field:
    kind = "?"

    def __init__(self):
        self.params: dict = {}

    def config(self) -> dict:
        raise NotImplementedError

    def __call__(self, x, d):
        raise NotImplementedError

    def set_params(self, values) -> None:
        """Replace parameters by name (for example from an optimiser), checking shapes."""
        for name, value in values.items():
            if name not in self.params:
                raise KeyError(f"{self.kind} field has no parameter {name!r}")
            old = self.params[name]
            if tuple(value.shape) != tuple(old.shape):
                raise ValueError(f"parameter {name!r} has shape {tuple(value.shape)}, "
                                 f"the {self.kind} field expects {tuple(old.shape)}")
            self.params[name] = value if isinstance(value, mi.TensorXf) else mi.TensorXf(value)

    def n_params(self) -> int:
        return int(sum(np.prod(p.shape) for p in self.params.values()))

    def _put(self, name, array):
        self.params[name] = mi.TensorXf(array)


class ClassicField(Field):
    """The report's network (the original NeRF's).

    gamma(x) with ``pos_freqs`` octaves plus x (63 inputs at L=10) -> ``depth`` ReLU layers
    of ``width`` with the input concatenated again after layer ``skip`` -> sigma through a
    ReLU and a ``width``-d feature (no activation); the feature plus gamma(d) with
    ``dir_freqs`` octaves plus d (27 inputs at L=4) -> one ReLU layer of ``view_width`` ->
    rgb through a sigmoid. ``encoding='none'`` feeds raw x and d (the report's ablation).

    A concatenation [a, b] @ W is computed as a @ W_a + b @ W_b, which is the same
    product without copying activations.
    """
    kind = "classic"

    def __init__(self, encoding: str = "frequency", width: int = 256, depth: int = 8, skip: int = 4,
                 view_width: int = 128, pos_freqs: int = 10, dir_freqs: int = 4, seed: int = 0):
        super().__init__()
        if encoding not in ("frequency", "none"):
            raise ValueError(f"encoding must be 'frequency' or 'none', not {encoding!r}")
        if depth < 1 or width < 1 or view_width < 1:
            raise ValueError("depth, width and view_width must be at least 1")
        self.encoding, self.width, self.depth, self.skip = encoding, width, depth, skip
        self.view_width, self.pos_freqs, self.dir_freqs, self.seed = view_width, pos_freqs, dir_freqs, seed
        n_x, n_d = self._input_widths()
        rng = np.random.default_rng(seed)
        for i in range(depth):
            fan_in = n_x if i == 0 else width + (n_x if i == skip + 1 else 0)
            w, b = mlp.init_dense(rng, fan_in, width)
            if i == skip + 1:  # split the skip layer's weights: [h, gamma(x)] @ W
                self._put(f"layer{i}.weight", w[:width])
                self._put(f"layer{i}.weight_input", w[width:])
            else:
                self._put(f"layer{i}.weight", w)
            self._put(f"layer{i}.bias", b)
        w, b = mlp.init_dense(rng, width, 1 + width)     # sigma and the feature
        self._put("sigma_feature.weight", w)
        self._put("sigma_feature.bias", b)
        w, b = mlp.init_dense(rng, width + n_d, view_width)
        self._put("view.weight", w[:width])
        self._put("view.weight_dir", w[width:])
        self._put("view.bias", b)
        w, b = mlp.init_dense(rng, view_width, 3)
        self._put("rgb.weight", w)
        self._put("rgb.bias", b)

    def config(self) -> dict:
        return dict(encoding=self.encoding, width=self.width, depth=self.depth, skip=self.skip,
                    view_width=self.view_width, pos_freqs=self.pos_freqs, dir_freqs=self.dir_freqs,
                    seed=self.seed)

    def _input_widths(self):
        if self.encoding == "none":
            return 3, 3
        return encoding.frequency_width(3, self.pos_freqs), encoding.frequency_width(3, self.dir_freqs)

    def _encode(self, x, d):
        if self.encoding == "none":
            return encoding.identity(x), encoding.identity(d)
        return encoding.frequency(x, self.pos_freqs), encoding.frequency(d, self.dir_freqs)

    def flops_per_sample(self) -> int:
        """Multiply-adds x 2 of one forward evaluation (backward costs about twice that)."""
        return 2 * sum(int(np.prod(p.shape)) for k, p in self.params.items() if "weight" in k)

    def __call__(self, x, d):
        p = self.params
        ex, ed = self._encode(x, d)
        gx, gd = mlp.rows(ex), mlp.rows(ed)
        h = gx
        for i in range(self.depth):
            z = h @ p[f"layer{i}.weight"] + p[f"layer{i}.bias"]
            if i == self.skip + 1:
                z = z + gx @ p[f"layer{i}.weight_input"]
            h = mlp.relu(z)
        sf = h @ p["sigma_feature.weight"] + p["sigma_feature.bias"]
        sigma = mlp.relu(mlp.column(sf, 0))
        feature = sf[:, 1:]
        v = mlp.relu(feature @ p["view.weight"] + gd @ p["view.weight_dir"] + p["view.bias"])
        c = mlp.sigmoid(v @ p["rgb.weight"] + p["rgb.bias"])
        rgb = mi.Color3f(mlp.column(c, 0), mlp.column(c, 1), mlp.column(c, 2))
        return sigma, rgb


FIELDS = {"classic": ClassicField}


def make_field(kind: str, **config) -> Field:
    if kind not in FIELDS:
        raise ValueError(f"unknown field {kind!r}; choose one of {', '.join(FIELDS)}")
    return FIELDS[kind](**config)
