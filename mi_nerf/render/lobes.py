"""How the lit field reflects at a scattering vertex with the ``diffuse`` phase: a Lambertian
lobe of its albedo a under a clear coat of weight k (``fields.material.MaterialField``),

    f(wi, wo) cos_o = a max(0, n . wo) / pi + k F(wi . h) D(h) G(wi, wo) / (4 |n . wi|),

h the half vector, D and G the GGX distribution of roughness ``COAT_ROUGHNESS``
and its shadowing, F the Fresnel reflectance of a dielectric of index ``COAT_IOR``:
the model ``train.materials`` fits (S and R there are these lobes' integrals under the
recorded light). Without learned materials k = 0 (the baked albedo alone).

``sample`` draws the coat's lobe (the visible normals of its microfacets) with probability
P = k F / (k F + mean(a)) and the cosine lobe otherwise; ``evaluate`` returns f cos and the
density of that mixture, which serves both the sampled direction's weight and the power
heuristic against next-event estimation. Directions are world vectors; ``wi`` points away
from the vertex, toward where the path came from.
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi

# The clear coat: a dielectric's index (plastics, varnish: ~1.5) and the GGX roughness of its
# microfacets.
COAT_IOR = 1.5
COAT_ROUGHNESS = 0.1


def _coat_share(wi_local, albedo, coat):
    """The probability of sampling the coat's lobe."""
    fresnel = mi.fresnel(dr.abs(wi_local.z), COAT_IOR)[0]
    w = coat * fresnel
    mean_albedo = (albedo.x + albedo.y + albedo.z) / 3.0
    return dr.select(w > 0, w / (w + mean_albedo + 1e-6), 0.0)


def evaluate(normal, wi, wo, albedo, coat):
    """(f cos_o ``mi.Color3f``, the mixture's density of ``wo`` per steradian) at vertices of
    unit ``normal`` (facing wi's side)."""
    frame = mi.Frame3f(normal)
    li, lo = frame.to_local(wi), frame.to_local(wo)
    distribution = mi.MicrofacetDistribution(mi.MicrofacetType.GGX, COAT_ROUGHNESS, True)
    up = (li.z > 0) & (lo.z > 0)
    h = dr.normalize(li + lo)
    fresnel = mi.fresnel(dr.dot(li, h), COAT_IOR)[0]
    specular = fresnel * distribution.eval(h) * distribution.G(li, lo, h) / (4.0 * dr.maximum(li.z, 1e-6))
    value = albedo * dr.maximum(lo.z, 0.0) * dr.inv_pi + coat * specular
    share = _coat_share(li, albedo, coat)
    pdf_coat = distribution.pdf(li, h) / (4.0 * dr.maximum(dr.dot(lo, h), 1e-6))
    pdf = (1.0 - share) * dr.maximum(lo.z, 0.0) * dr.inv_pi + share * pdf_coat
    return dr.select(up, value, 0.0), dr.select(up, pdf, 0.0)


def sample(normal, wi, albedo, coat, u1, u2):
    """(unit world direction, its weight f cos / pdf ``mi.Color3f``, its density) drawn from
    the mixture with uniform ``u1`` (which lobe) and 2D ``u2``."""
    frame = mi.Frame3f(normal)
    li = frame.to_local(wi)
    distribution = mi.MicrofacetDistribution(mi.MicrofacetType.GGX, COAT_ROUGHNESS, True)
    h, _ = distribution.sample(dr.select(li.z > 0, li, mi.Vector3f(0, 0, 1)), u2)
    diffuse = mi.warp.square_to_cosine_hemisphere(u2)
    on_coat = u1 < _coat_share(li, albedo, coat)
    lo = dr.select(on_coat, mi.reflect(li, h), diffuse)
    wo = frame.to_world(lo)
    value, pdf = evaluate(normal, wi, wo, albedo, coat)
    weight = dr.select(pdf > 0, value / dr.maximum(pdf, 1e-12), 0.0)
    return wo, weight, pdf
