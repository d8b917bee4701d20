"""Radiance fields: (position x, unit direction d) -> (density sigma >= 0, colour rgb in [0, 1]).

Every field has ``kind`` (the name used in XML and on the command line), ``config()``
(the hyper-parameters, JSON-serialisable), ``params`` (a dict of named, differentiable
``mi.TensorXf``) and ``__call__(x, d) -> (sigma, rgb)`` on ``mi.Point3f`` / ``mi.Vector3f``
arrays of width M. Densities are per scene unit; colours sRGB.

``make_field(kind, **config)`` builds one; ``ClassicField`` is the report's network,
``HashField`` an Instant-NGP-style hash-grid field.
"""
from __future__ import annotations

import contextlib

import drjit as dr
import mitsuba as mi
import numpy as np

from . import encoding, mlp
from .frozen import FrozenFunction
from .errors import InputError


ENCODINGS = ("frequency", "none")  # of the classic field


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

    # Fields whose colour network reads features of the density network can be evaluated
    # in two parts: ``geometry(x) -> (sigma (M,), features)`` for every sample, then
    # ``color(features, d) -> rgb`` only where the sample's weight matters (rendering).
    two_part = False
    # Fields with deferred shading composite per-sample ``channels(out)`` of ``geometry``
    # along each ray, then ``shade(acc, opacity, d)`` once per ray (``HashField``).
    deferred = False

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


class HashField(Field):
    """A hash-grid field in the manner of Instant-NGP, sized for a CPU.

    x in the box [-bound, bound]^3 -> multiresolution hash encoding (``levels`` x
    ``features`` values; training sets ``max_resolution`` to what its images resolve,
    ``config.finest_resolution``) -> density MLP (one hidden ReLU layer of ``hidden``) -> log-density
    and more outputs; sigma = exp(log-density) (clamped at e^15), zero outside the box.

    How colour is made (``shading``):

    - ``"sample"`` (Instant-NGP's): the density MLP's ``geo_features`` features plus
      spherical harmonics of d up to ``sh_degree`` -> colour MLP (``color_layers`` hidden
      ReLU layers of ``color_hidden``) -> rgb through a sigmoid, at every sample.
    - ``"deferred"`` (SNeRG's deferred shading): the density MLP also gives each sample a
      diffuse colour c_d and ``geo_features`` specular features v (both through a sigmoid);
      the ray composites them like colours, C_d = sum_i w_i c_d,i and V = sum_i w_i v_i, and
      the colour MLP runs once per ray on (C_d, V, SH(d)), adding a view-dependent residual
      r in (-1, 1): the ray's colour is C_d + O r + (1 - O) background (O its opacity).
      The colour network then costs one evaluation per ray instead of one per sample.
    """
    kind = "hash"

    def __init__(self, levels: int = 12, features: int = 2, log2_table: int = 17, base_resolution: int = 16,
                 max_resolution: int = 1024, hidden: int = 32, geo_features: int | None = None,
                 color_hidden: int = 64, color_layers: int = 2, sh_degree: int = 3, bound: float = 1.5,
                 shading: str = "deferred", seed: int = 0):
        super().__init__()
        if shading not in SHADINGS:
            raise InputError(f"hash field: shading must be one of {', '.join(SHADINGS)}, not {shading!r}")
        if geo_features is None:
            geo_features = DEFAULT_GEO_FEATURES[shading]
        if min(levels, features, hidden, geo_features, color_hidden, color_layers) < 1 or not bound > 0:
            raise InputError("hash field: levels, features, hidden, geo_features, color_hidden, color_layers "
                             "and bound must be positive")
        self.options = dict(levels=levels, features=features, log2_table=log2_table,
                            base_resolution=base_resolution, max_resolution=max_resolution, hidden=hidden,
                            geo_features=geo_features, color_hidden=color_hidden, color_layers=color_layers,
                            sh_degree=sh_degree, bound=bound, shading=shading, seed=seed)
        self.bound, self.sh_degree, self.color_layers = bound, sh_degree, color_layers
        self.deferred = shading == "deferred"
        self.two_part = not self.deferred
        # Per-sample outputs of the density MLP after the log-density: the features, and
        # for deferred shading first the diffuse colour.
        self.n_channels = geo_features + (3 if self.deferred else 0)
        self._frozen_fns = {}
        self.grid = encoding.hash_grid(levels, features, log2_table, base_resolution, max_resolution, seed)
        self.params["grid"] = mi.TensorXf(self.grid.data)
        rng = np.random.default_rng(seed)
        n_sh = (sh_degree + 1) ** 2
        layers = [("density0", levels * features, hidden), ("density1", hidden, 1 + self.n_channels),
                  ("color0", self.n_channels + n_sh, color_hidden)]
        layers += [(f"color{i}", color_hidden, color_hidden) for i in range(1, color_layers)]
        layers += [(f"color{color_layers}", color_hidden, 3)]
        for name, fan_in, fan_out in layers:
            w, b = mlp.init_dense(rng, fan_in, fan_out)
            if name == "color0":  # W @ [geo, sh(d)] as W_geo @ geo + W_dir @ sh
                self._put("color0.weight", w[:, :self.n_channels])
                self._put("color0.weight_dir", w[:, self.n_channels:])
            else:
                self._put(f"{name}.weight", w)
            self._put(f"{name}.bias", b)

    def config(self) -> dict:
        return dict(self.options)

    def geometry(self, x):
        """(sigma (M,), the density MLP's 1 + n_channels outputs: a tensor (F, M), or a list
        of F ``mi.Float``; read them with ``mlp.row``).

        Without gradients (nothing in the evaluation tracks them; LLVM backend) the density
        MLP runs per sample in the encoding's kernel (``mlp.per_sample``), not as tensor
        products, and gives a list: its rows are computed together where they are evaluated
        together (a tensor would evaluate them one kernel each)."""
        p = self.params
        u = (mi.Vector3f(x) + self.bound) * (0.5 / self.bound)
        inside = dr.all((u >= 0.0) & (u <= 1.0))
        features = encoding.hash_grid_features(self.grid, p["grid"].array, dr.clip(u, 0.0, 1.0))
        if _per_sample(p, x):  # rendering, the density pre-pass, grid updates: one kernel
            out = mlp.per_sample(p, ["density0", "density1"], features)
            log_density = out[0]
        else:
            out = mlp.dense(p, "density1", mlp.relu(mlp.dense(p, "density0", mlp.stack(features))))
            log_density = mlp.row(out, 0)
        sigma = dr.select(inside, dr.exp(dr.minimum(log_density, 15.0)), 0.0)
        return sigma, out

    def density(self, x):
        """sigma (M,) without gradients (the occupancy grid, training's pre-pass, export),
        skipping the colour network; a frozen function (``frozen.FrozenFunction``)."""
        return self._frozen("density", x)

    def sampled(self, x):
        """(sigma (M,), the ``channels`` a ray composites) without gradients (rendering's
        waves, deferred shading); a frozen function: tracing the encoding costs ~5 ms a call
        whatever the number of samples, and a frame evaluates a dozen waves."""
        return self._frozen("sampled", x)

    def _frozen(self, name, x):
        if name not in self._frozen_fns:
            self._frozen_fns[name] = FrozenFunction(getattr(self, "_" + name))
        # Detached: parameters that take part in AD would be recorded with their AD graph.
        params = {k: dr.detach(v) for k, v in self.params.items()}
        x = dr.detach(mi.Point3f(x))
        dr.eval(x)  # (an unevaluated input would be evaluated while recording)
        return self._frozen_fns[name](params, x)

    def _density(self, params, x):
        with dr.suspend_grad(), self.using(params):
            return self.geometry(x)[0]

    def _sampled(self, params, x):
        with dr.suspend_grad(), self.using(params):
            sigma, out = self.geometry(x)
            return sigma, self.channels(out)

    def __call__(self, x, d):
        sigma, out = self.geometry(x)
        if self.deferred:  # a sample seen alone, as an opaque ray would see it
            return sigma, self.shade(self.channels(out), 1.0, d)
        return sigma, self.color(out, d)

    def color(self, out, d):
        """rgb (M,) from ``geometry``'s features and unit directions ``mi.Vector3f``
        (per-sample shading)."""
        return self._color_mlp(out[1:], d, offset=False)

    def channels(self, out) -> tuple:
        """The values a ray composites (deferred shading): ``n_channels`` ``mi.Float`` per
        sample, the diffuse rgb then the specular features, each in (0, 1)."""
        return tuple(mlp.sigmoid(mlp.row(out, k)) for k in range(1, 1 + self.n_channels))

    def shade(self, acc, opacity, d):
        """Deferred shading: the rgb of rays (before their background) from their composited
        ``channels`` ``acc`` (a tuple of ``mi.Float`` (R,)), opacity (R,) and unit
        directions d (R,): C_d + O r, with r the colour MLP's view-dependent residual."""
        residual = self._color_mlp(acc, d, offset=True)
        return mi.Color3f(acc[0], acc[1], acc[2]) + opacity * residual

    def _color_mlp(self, inputs, d, offset: bool):
        """The colour MLP on ``inputs`` (a list of F ``mi.Float`` (M,) or a tensor (F, M)) and
        SH(d): rgb in (0, 1), or in (-1, 1) with ``offset`` (a residual). Per sample without
        gradients, as ``geometry``."""
        p = self.params
        sh = encoding.spherical_harmonics(d, self.sh_degree)
        names = [f"color{i}" for i in range(self.color_layers + 1)]
        if _per_sample(p, d, inputs):
            z = mlp.per_sample(p, names, mlp.rows(inputs), dir=sh)
        else:
            x = inputs if isinstance(inputs, mi.TensorXf) else mlp.stack(list(inputs))
            h = mlp.relu(mlp.dense(p, names[0], x, dir=mlp.stack(sh)))
            for name in names[1:-1]:
                h = mlp.relu(mlp.dense(p, name, h))
            z = mlp.rows(mlp.dense(p, names[-1], h))
        c = [mlp.sigmoid(v) for v in z]
        if offset:
            c = [2.0 * v - 1.0 for v in c]
        return mi.Color3f(*c)


def _per_sample(params: dict, *inputs) -> bool:
    """Whether to evaluate a network sample by sample (``mlp.per_sample``): when nothing in
    the evaluation tracks gradients (no parameter, no input), on the LLVM backend, where it
    was measured twice as fast as tensor products. (On CUDA, cooperative vectors go through
    OptiX and are fastest in half precision; not measured here, so the products stay.)"""
    if dr.backend_v(mi.Float) != dr.JitBackend.LLVM:
        return False
    return not tracks_gradients(params, *inputs)


def tracks_gradients(params: dict, *inputs) -> bool:
    """Whether an evaluation with ``params`` at ``inputs`` would record an AD graph."""
    return dr.grad_enabled(inputs) or any(dr.grad_enabled(v) for v in params.values())


SHADINGS = ("deferred", "sample")
# Features after the log-density: Instant-NGP's 15 for per-sample shading; for deferred
# shading each is composited along the ray, and 4 is SNeRG's count.
DEFAULT_GEO_FEATURES = {"sample": 15, "deferred": 4}


FIELDS = {"classic": ClassicField, "hash": HashField}


def make_field(kind: str, **config) -> Field:
    if kind not in FIELDS:
        raise InputError(f"unknown field {kind!r}; choose one of {', '.join(FIELDS)}")
    return FIELDS[kind](**config)
