"""The hash field: a multiresolution hash grid and small networks, in the manner of Instant-NGP."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import contraction, encoding, fused, mlp
from .base import Field, evaluates_per_sample
from .frozen import FrozenFunction
from ..errors import InputError

SHADINGS = ("deferred", "sample")
# Features after the log-density: Instant-NGP's 15 for per-sample shading; for deferred
# shading each is composited along the ray, and 4 is SNeRG's count.
DEFAULT_GEO_FEATURES = {"sample": 15, "deferred": 4}


class HashField(Field):
    """A hash-grid field in the manner of Instant-NGP, sized for a CPU.

    x in the box [-bound, bound]^3 -> multiresolution hash encoding (``levels`` x
    ``features`` values; training sets ``max_resolution`` to what its images resolve,
    ``config.finest_resolution``) -> density MLP (one hidden ReLU layer of ``hidden``) -> log-density
    and more outputs; sigma = exp(log-density) (clamped at e^15), zero outside the box.
    With ``contract`` the field reaches to infinity: x is first ``contraction.warp``ed with
    inner half-size ``bound`` (the box is kept, the rest of space fills the shell out to
    [-2 bound, 2 bound]^3), and the encoding spans that cube.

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
                 shading: str = "deferred", seed: int = 0, contract: bool = False):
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
                            sh_degree=sh_degree, bound=bound, shading=shading, seed=seed, contract=bool(contract))
        self.contract = bool(contract)
        self.bound, self.sh_degree, self.color_layers = bound, sh_degree, color_layers
        self.shading = shading
        # Per-sample outputs of the density MLP after the log-density: the features, and
        # for deferred shading first the diffuse colour.
        self.n_channels = geo_features + (3 if shading == "deferred" else 0)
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
        together (a tensor would evaluate them one kernel each). With gradients to the parameters
        alone (training) the encoding and the density MLP are one custom operation with a
        hand-derived backward pass (``fused``), also a list; with gradients through x (pose
        refinement) tensor products."""
        p = self.params
        if self.contract:
            u = (mi.Vector3f(contraction.warp(x, self.bound)) + 2.0 * self.bound) * (0.25 / self.bound)
        else:
            u = (mi.Vector3f(x) + self.bound) * (0.5 / self.bound)
        inside = dr.all((u >= 0.0) & (u <= 1.0))
        u = dr.clip(u, 0.0, 1.0)
        if evaluates_per_sample(p, x):  # rendering, the density pre-pass, grid updates: one kernel
            out = mlp.per_sample(p, ["density0", "density1"], encoding.hash_grid_features(self.grid, p["grid"].array, u))
        elif fused.applies(u):  # training: a hand-derived backward pass
            out = fused.density_network(self.grid, p["grid"].array, *(p[f"density{i}.{k}"] for i in (0, 1)
                                                                       for k in ("weight", "bias")), u)
        else:  # pose refinement (gradients through u), CUDA
            features = encoding.hash_grid_features(self.grid, p["grid"].array, u)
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
        waves, deferred shading); a frozen function: tracing the encoding costs the same whatever
        the number of samples, and a frame evaluates a dozen waves."""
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
        if self.shading == "deferred":  # a sample seen alone, as an opaque ray would see it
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
        if evaluates_per_sample(p, d, inputs):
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
