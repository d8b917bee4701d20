"""How the lit field reflects at a scattering vertex with the ``diffuse`` phase: a Lambertian
lobe of its albedo a under a smooth clear coat of weight k (``fields.material.MaterialField``;
Mitsuba's ``plastic``, whose interface is a perfect mirror), k the share of the surface the coat
covers:

    f(wi, wo) cos_o = a g(wi, wo) max(0, n . wo) / pi + k F(n . wi) delta(wo - reflect(wi, n)),
    g = 1 - k + k t(n . wi) t(n . wo),   t = (1 - F) / (1 - F_dr),

F the Fresnel reflectance of a dielectric of index ``COAT_IOR``, F_dr its cosine-weighted mean
over the hemisphere: the light the coat reflects does not reach the paint, on the way in or out
(``through``), so a coated surface's diffuse light dims toward grazing angles, as Mitsuba's
plastic's does; t is normalised to a mean of 1 (under an even light, seen from everywhere, the
coat moves the diffuse light between angles, it does not dim it), so that one paint reads as
one albedo whatever k the fit gives a patch of it (unnormalised, a fully coated patch's albedo
came out above a bare one's of the same paint: docs/benchmarks.md). The plastic's own
constant, 1 / (eta^2 (1 - F_dr,internal)) against this 1 / (1 - F_dr)^2, is the albedo's (a
common scale). This is the model ``train.materials`` fits (S, S_T and R there are these
lobes' integrals under the recorded light). Without learned materials k = 0 (the baked albedo
alone).

Why smooth: the project's lego is smooth plastic, and a rough coat (GGX of roughness 0.1, tried
first) put highlights of point lights and suns where the true surface shows none, because the
field's normals are off by tens of degrees; a mirror coat reflects a delta light only in a
measure-zero direction, as the plastic does (docs/benchmarks.md). A rough gloss (a phone
capture's) is not modelled: its mean over the views goes into the albedo.

``sample`` draws the mirror direction with probability P = k F / (k F + mean(a)) (a delta:
``delta`` true, no density, MIS weight 1 for the emitter it reaches) and the cosine lobe
otherwise; ``evaluate`` returns the non-delta part, a g cos / pi, with its density (1 - P) cos /
pi, which serves both the sampled direction's weight and the power heuristic against next-event
estimation (which never finds the mirror). Directions are world vectors; ``wi`` points away from
the vertex, toward where the path came from.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

# The clear coat: a dielectric's index (plastics, varnish: ~1.5).
COAT_IOR = 1.5


def mirror(normal, wi) -> tuple:
    """(the coat's mirror direction of unit ``wi`` about unit ``normal``, world; its Fresnel
    reflectance F(n . wi); whether wi is above the surface)."""
    cos = dr.dot(normal, wi)
    return 2.0 * cos * normal - wi, mi.fresnel(dr.abs(cos), COAT_IOR)[0], cos > 0


def through(cos):
    """t = (1 - F(|cos|)) / (1 - F_dr): the share of light the coat lets through to the paint at
    an angle of cosine ``cos`` to its normal, over its cosine-weighted mean (the module's
    docstring)."""
    return (1.0 - mi.fresnel(dr.abs(cos), COAT_IOR)[0]) / (1.0 - mi.fresnel_diffuse_reflectance(COAT_IOR))


def _coat_share(fresnel, albedo, coat):
    """The probability of sampling the coat's mirror direction, from its Fresnel reflectance."""
    w = coat * fresnel
    mean_albedo = (albedo.x + albedo.y + albedo.z) / 3.0
    return dr.select(w > 0, w / (w + mean_albedo + 1e-6), 0.0)


def _diffuse(normal, wi, wo, albedo, coat, share):
    """(a g cos_o / pi, (1 - share) cos_o / pi), zero unless wi and wo are above the surface."""
    cos_i, cos_o = dr.dot(normal, wi), dr.dot(normal, wo)
    up = (cos_i > 0) & (cos_o > 0)
    diffuse = dr.maximum(cos_o, 0.0) * dr.inv_pi
    g = 1.0 - coat + coat * through(cos_i) * through(cos_o)
    return dr.select(up, albedo * (g * diffuse), 0.0), dr.select(up, (1.0 - share) * diffuse, 0.0)


def evaluate(normal, wi, wo, albedo, coat):
    """(f cos_o ``mi.Color3f`` of the diffuse lobe, its density per steradian in the mixture)
    at vertices of unit ``normal`` (facing wi's side): the coat's delta is never evaluated."""
    return _diffuse(normal, wi, wo, albedo, coat, _coat_share(mirror(normal, wi)[1], albedo, coat))


def sample(normal, wi, albedo, coat, u1, u2):
    """(unit world direction, its weight ``mi.Color3f``, its density, whether it is the coat's
    delta) drawn from the mixture with uniform ``u1`` (which lobe) and 2D ``u2``: the mirror's
    weight k F / P, the cosine lobe's f cos / pdf."""
    reflected, fresnel, above = mirror(normal, wi)
    share = _coat_share(fresnel, albedo, coat)
    on_coat = u1 < share
    diffuse = mi.Frame3f(normal).to_world(mi.warp.square_to_cosine_hemisphere(u2))
    value, pdf = _diffuse(normal, wi, diffuse, albedo, coat, share)
    weight = dr.select(pdf > 0, value / dr.maximum(pdf, 1e-12), 0.0)
    coat_weight = dr.select(above & (share > 0), coat * fresnel / dr.maximum(share, 1e-12), 0.0)
    wo = dr.select(on_coat, reflected, diffuse)
    return (wo, dr.select(on_coat, mi.Color3f(coat_weight), weight), dr.select(on_coat, 0.0, pdf),
            on_coat & above)
