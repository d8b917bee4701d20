"""What a field's surface is made of: its diffuse albedo and clear coat, learned beside the
radiance field.

A ``MaterialField`` maps a point x of the field's frame to a diffuse albedo a(x), linear RGB
in (0, 1), and the weight k(x) in (0, 1) of a clear coat over it (a dielectric of index 1.5,
as plastic or varnish: ``render.irradiance.coat``): a small multiresolution hash grid over the
field's box (the same box, and with ``contract`` the same warp, as the ``hashgrid.HashField``
it describes), one hidden ReLU layer and a sigmoid. Where the radiance field's density says a surface is, a(x) is its Lambertian
reflectance: it reflects (a / pi) E of the irradiance E it receives, whatever the light, where
the coat is not (the share k of the surface it covers reflects k F and lets the rest in and out
of the paint: ``render.lobes``)
(``train.materials`` fits it through the light a dataset recorded; the ``nerf`` integrator
lights it with the scene's).

Why a field of its own rather than another output of the density network: the geometry is
trained first, on its own, and then stays fixed (the albedo is fitted under it), so its
network is not disturbed; and the albedo, smoother than the geometry, needs a coarser grid
than the geometry's (its finest resolution ``max_resolution``: ``train.materials`` takes half
the geometry's), whose fewer parameters a few minutes of fitting can settle. The shading normal is not a parameter: it is the density's, from
the depth of rays beside the one that meets the surface (``render.normals.probe``).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from . import contraction, encoding, mlp
from .base import evaluates_per_sample
from ..errors import InputError


# The coat weight's initial logit: k = sigmoid(-3) ~ 0.05.
COAT_START = -3.0


class MaterialField:
    kind = "albedo"
    BASE_RESOLUTION = 8

    def __init__(self, bound: float = 1.5, contract: bool = False, levels: int = 8, features: int = 2,
                 log2_table: int = 16, base_resolution: int = BASE_RESOLUTION, max_resolution: int = 128, hidden: int = 32,
                 seed: int = 1):
        if min(levels, features, hidden) < 1 or not bound > 0:
            raise InputError("material field: levels, features, hidden and bound must be positive")
        self.options = dict(bound=float(bound), contract=bool(contract), levels=levels, features=features,
                            log2_table=log2_table, base_resolution=base_resolution,
                            max_resolution=max_resolution, hidden=hidden, seed=seed)
        self.bound, self.contract = float(bound), bool(contract)
        self.grid = encoding.hash_grid(levels, features, log2_table, base_resolution, max_resolution, seed)
        self.params = {"grid": mi.TensorXf(self.grid.data)}
        rng = np.random.default_rng(seed)
        for name, fan_in, fan_out in (("albedo0", levels * features, hidden), ("albedo1", hidden, 4)):
            w, b = mlp.init_dense(rng, fan_in, fan_out)
            if name == "albedo1":
                b[3] = COAT_START  # the coat starts nearly off: the data turns it on where it needs it
            self.params[f"{name}.weight"], self.params[f"{name}.bias"] = mi.TensorXf(w), mi.TensorXf(b)

    def config(self) -> dict:
        return dict(self.options)

    def set_params(self, values: dict) -> None:
        """Replace parameters by name, checking names and shapes."""
        for name, value in values.items():
            if name not in self.params:
                raise KeyError(f"material field has no parameter {name!r}")
            if tuple(value.shape) != tuple(self.params[name].shape):
                raise InputError(f"material parameter {name!r} has shape {tuple(value.shape)}, "
                                 f"expected {tuple(self.params[name].shape)}")
            self.params[name] = value if isinstance(value, mi.TensorXf) else mi.TensorXf(value)

    def albedo(self, x) -> "mi.Color3f":
        """a(x) (M,), linear RGB in (0, 1), at points ``mi.Point3f`` of the field's frame
        (outside its box: the box's nearest face's). Differentiable in the parameters."""
        return self.evaluate(x)[0]

    def evaluate(self, x) -> tuple:
        """(a(x) ``mi.Color3f``, the clear coat's weight k(x) ``mi.Float`` in (0, 1)) at points
        ``x`` (as ``albedo``): the surface reflects a / pi of its irradiance, and k times
        what a clear coat of index 1.5 reflects (``render.irradiance.coat``)."""
        p = self.params
        if self.contract:
            u = (mi.Vector3f(contraction.warp(x, self.bound)) + 2.0 * self.bound) * (0.25 / self.bound)
        else:
            u = (mi.Vector3f(x) + self.bound) * (0.5 / self.bound)
        u = dr.clip(dr.detach(u), 0.0, 1.0)
        features = encoding.hash_grid_features(self.grid, p["grid"].array, u)
        if evaluates_per_sample(p, u):
            z = mlp.per_sample(p, ["albedo0", "albedo1"], features)
        else:
            z = mlp.rows(mlp.dense(p, "albedo1", mlp.relu(mlp.dense(p, "albedo0", mlp.stack(features)))))
        a = [mlp.sigmoid(v) for v in z]
        return mi.Color3f(a[0], a[1], a[2]), a[3]

    def n_params(self) -> int:
        return int(sum(np.prod(v.shape) for v in self.params.values()))
