"""The lit field's vertex lobe (``render.lobes``): its non-delta density integrates to the
diffuse share, its samples' weights are f cos / pdf or the mirror's k F / P, and without a coat
it is Lambert's."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from mi_nerf.render import lobes

N = 1 << 16


def _setup(coat):
    rng = np.random.default_rng(3)
    normal = mi.Vector3f(0.0, 0.0, 1.0) + dr.zeros(mi.Vector3f, N)
    wi = dr.normalize(mi.Vector3f(0.6, 0.1, 0.8)) + dr.zeros(mi.Vector3f, N)
    albedo = mi.Color3f(0.6, 0.3, 0.1) + dr.zeros(mi.Color3f, N)
    return rng, normal, wi, albedo, mi.Float(coat) + dr.zeros(mi.Float, N)


def _uniform_sphere(rng):
    u = mi.Point2f(*[mi.Float(rng.random(N).astype(np.float32)) for _ in range(2)])
    return mi.warp.square_to_uniform_sphere(u)


def test_without_a_coat_the_lobe_is_lamberts():
    rng, normal, wi, albedo, coat = _setup(0.0)
    wo = _uniform_sphere(rng)
    value, pdf = lobes.evaluate(normal, wi, wo, albedo, coat)
    cos = np.maximum(np.array(wo.z), 0)
    assert np.allclose(np.array(value)[0], 0.6 * cos / math.pi, atol=1e-6)
    assert np.allclose(np.array(pdf), cos / math.pi, atol=1e-6)


def test_the_density_integrates_to_its_diffuse_share_and_the_weights_to_the_reflectance():
    """The mixture's non-delta density integrates to 1 - P; the samples' mean weight is the
    lobe's reflectance a + k F (the diffuse part by uniform integration, the mirror's in closed
    form); mirror samples are deltas in the mirror direction, weight k F / P."""
    for k in (0.0, 0.5, 1.0):
        rng, normal, wi, albedo, coat = _setup(k)
        fresnel = float(np.array(mi.fresnel(mi.Float(0.8), lobes.COAT_IOR)[0])[0])
        share = k * fresnel / (k * fresnel + (0.6 + 0.3 + 0.1) / 3 + 1e-6) if k > 0 else 0.0
        wo = _uniform_sphere(rng)
        value, pdf = lobes.evaluate(normal, wi, wo, albedo, coat)
        # Monte Carlo over the sphere (density 1 / 4 pi): the integral of pdf, and of f cos
        assert abs(np.mean(np.array(pdf)) * 4 * math.pi - (1 - share)) < 0.03, k
        diffuse = np.mean(np.array(value), axis=1) * 4 * math.pi
        u1 = mi.Float(rng.random(N).astype(np.float32))
        u2 = mi.Point2f(*[mi.Float(rng.random(N).astype(np.float32)) for _ in range(2)])
        wo_s, weight, pdf_s, delta = lobes.sample(normal, wi, albedo, coat, u1, u2)
        delta = np.array(delta)
        assert abs(delta.mean() - share) < 0.01, k
        value_s, pdf_e = lobes.evaluate(normal, wi, wo_s, albedo, coat)
        ok = ~delta & (np.array(pdf_s) > 0)
        assert np.allclose(np.array(pdf_s)[~delta], np.array(pdf_e)[~delta])
        assert np.allclose(np.array(weight)[:, ok], np.array(value_s)[:, ok] / np.array(pdf_s)[ok], rtol=1e-4)
        if k > 0:   # the mirror: reflect(wi) = (-0.6, -0.1, 0.8) / |.|, weight k F / P, no density
            w = np.array(wo_s)[:, delta]
            assert np.allclose(w, (np.array([-0.6, -0.1, 0.8]) / np.linalg.norm([0.6, 0.1, 0.8]))[:, None], atol=1e-5)
            assert np.allclose(np.array(weight)[:, delta], k * fresnel / share, rtol=1e-3)
            assert np.all(np.array(pdf_s)[delta] == 0)
        # E[weight] is the lobe's reflectance, by sampling as by integration
        assert np.allclose(np.mean(np.array(weight), axis=1), diffuse + k * fresnel, rtol=0.03), k


def test_fully_coated_the_diffuse_lobe_is_mitsubas_plastic():
    """At k = 1 the diffuse lobe is Mitsuba's ``plastic`` (index 1.5 in air, its specular a
    delta that ``eval`` leaves out) up to a constant: a (1 - F(cos_i)) (1 - F(cos_o)) cos_o / pi
    over (1 - F_dr)^2 (the coat's transmittance normalised to its mean, F_dr the cosine-weighted
    mean of F) here, times 1 / (eta^2 (1 - F_dr,internal)) there."""
    rng, normal, wi, albedo, coat = _setup(1.0)
    wo = _uniform_sphere(rng)
    value, _ = lobes.evaluate(normal, wi, wo, albedo, coat)
    plastic = mi.load_dict({"type": "plastic", "int_ior": 1.5, "ext_ior": 1.0,
                            "diffuse_reflectance": {"type": "rgb", "value": [0.6, 0.3, 0.1]}})
    si = dr.zeros(mi.SurfaceInteraction3f, N)
    si.wi, si.sh_frame = mi.Vector3f(wi), mi.Frame3f(normal)
    reference = np.array(plastic.eval(mi.BSDFContext(), si, wo))   # (local frame = world: the normal is z)
    constant = (1.0 - mi.fresnel_diffuse_reflectance(1.5)) ** 2 / (1.5 ** 2 * (1.0 - mi.fresnel_diffuse_reflectance(1 / 1.5)))
    np.testing.assert_allclose(np.array(value) * constant, reference, rtol=1e-4, atol=1e-7)
