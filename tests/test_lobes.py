"""The lit field's vertex lobe (``render.lobes``): its density integrates to one, its samples'
weights are f cos / pdf, and without a coat it is Lambert's."""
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


def test_the_density_integrates_to_one_and_the_weights_to_the_albedo():
    for k in (0.0, 0.5, 1.0):
        rng, normal, wi, albedo, coat = _setup(k)
        wo = _uniform_sphere(rng)
        value, pdf = lobes.evaluate(normal, wi, wo, albedo, coat)
        # Monte Carlo over the sphere (density 1 / 4 pi): the integral of pdf, and of f cos
        assert abs(np.mean(np.array(pdf)) * 4 * math.pi - 1) < 0.03, k
        reflected = np.mean(np.array(value), axis=1) * 4 * math.pi
        u1 = mi.Float(rng.random(N).astype(np.float32))
        u2 = mi.Point2f(*[mi.Float(rng.random(N).astype(np.float32)) for _ in range(2)])
        wo_s, weight, pdf_s = lobes.sample(normal, wi, albedo, coat, u1, u2)
        value_s, pdf_e = lobes.evaluate(normal, wi, wo_s, albedo, coat)
        assert np.allclose(np.array(pdf_s), np.array(pdf_e))
        ok = np.array(pdf_s) > 0
        assert np.allclose(np.array(weight)[:, ok], np.array(value_s)[:, ok] / np.array(pdf_s)[ok], rtol=1e-4)
        assert np.all(np.array(weight)[:, ~ok] == 0)
        # E[weight] is the lobe's reflectance, by sampling as by uniform integration
        assert np.allclose(np.mean(np.array(weight), axis=1), reflected, rtol=0.03), k
