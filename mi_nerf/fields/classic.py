"""The classic field: the report's network (the original NeRF's MLP)."""
from __future__ import annotations

import numpy as np
import mitsuba as mi

from . import encoding, mlp
from .base import Field
from ..errors import InputError

ENCODINGS = ("frequency", "none")


class ClassicField(Field):
    """The report's network (the original NeRF's).

    gamma(x) with ``pos_freqs`` octaves plus x (63 inputs at L=10) -> ``depth`` ReLU layers
    of ``width`` with the input concatenated again after layer ``skip`` -> sigma through a
    ReLU and a ``width``-d feature (no activation); the feature plus gamma(d) with
    ``dir_freqs`` octaves plus d (27 inputs at L=4) -> one ReLU layer of ``view_width`` ->
    rgb through a sigmoid. ``encoding='none'`` feeds raw x and d (the report's ablation).

    Products with a concatenation (the skip, the view branch) use ``mlp.dense``'s split
    weights: the same product without copying activations.
    """
    kind = "classic"

    def __init__(self, encoding: str = "frequency", width: int = 256, depth: int = 8, skip: int = 4,
                 view_width: int = 128, pos_freqs: int = 10, dir_freqs: int = 4, seed: int = 0):
        super().__init__()
        if encoding not in ENCODINGS:
            raise InputError(f"encoding must be 'frequency' or 'none', not {encoding!r}")
        if depth < 1 or width < 1 or view_width < 1:
            raise InputError("depth, width and view_width must be at least 1")
        self.encoding, self.width, self.depth, self.skip = encoding, width, depth, skip
        self.view_width, self.pos_freqs, self.dir_freqs, self.seed = view_width, pos_freqs, dir_freqs, seed
        n_x, n_d = self._input_widths()
        rng = np.random.default_rng(seed)
        for i in range(depth):
            fan_in = n_x if i == 0 else width + (n_x if i == skip + 1 else 0)
            w, b = mlp.init_dense(rng, fan_in, width)
            if i == skip + 1:  # split the skip layer's weights: W @ [h, gamma(x)]
                self._put(f"layer{i}.weight", w[:, :width])
                self._put(f"layer{i}.weight_input", w[:, width:])
            else:
                self._put(f"layer{i}.weight", w)
            self._put(f"layer{i}.bias", b)
        w, b = mlp.init_dense(rng, width, 1 + width)     # sigma and the feature
        # A ReLU density that starts negative everywhere gets no gradient and never
        # recovers (small networks do this often): start it slightly positive.
        b[0] = 0.1
        self._put("sigma_feature.weight", w)
        self._put("sigma_feature.bias", b)
        w, b = mlp.init_dense(rng, width + n_d, view_width)
        self._put("view.weight", w[:, :width])
        self._put("view.weight_dir", w[:, width:])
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
        gx, gd = mlp.stack(ex), mlp.stack(ed)
        h = gx
        for i in range(self.depth):
            skip = {"input": gx} if i == self.skip + 1 else {}
            h = mlp.relu(mlp.dense(p, f"layer{i}", h, **skip))
        sf = mlp.dense(p, "sigma_feature", h)
        sigma = mlp.relu(mlp.row(sf, 0))
        v = mlp.relu(mlp.dense(p, "view", sf[1:], dir=gd))
        c = mlp.sigmoid(mlp.dense(p, "rgb", v))
        rgb = mi.Color3f(mlp.row(c, 0), mlp.row(c, 1), mlp.row(c, 2))
        return sigma, rgb
