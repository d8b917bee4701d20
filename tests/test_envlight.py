"""The environment light a capture's materials are fitted under (``render.envlight``): its texels
are Mitsuba's envmap's, and the light-free samples give back ``irradiance``'s estimates."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import Ball
from mi_nerf.data import images
from mi_nerf.render import envlight, irradiance, tracing

UPS = [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), (0.3, -0.5, 0.81)]


@pytest.mark.parametrize("up", UPS)
def test_texels_are_mitsubas_envmap_texels(tmp_path, up):
    """A map lit in one texel, loaded by Mitsuba's envmap through ``scene_xml``: that texel's
    centre sees it whole (1), the centres of texels two away nothing; ``bins`` of the centres
    (but the poles') are the texels; the solid angles sum to 4 pi."""
    up = np.array(up) / np.linalg.norm(up)
    texel = 5 * envlight.WIDTH + 9
    value = np.zeros((envlight.HEIGHT * envlight.WIDTH, 3), np.float32)
    value[texel] = 1.0
    images.write_exr(tmp_path / "light.exr", value.reshape(envlight.HEIGHT, envlight.WIDTH, 3))
    (tmp_path / "light.xml").write_text(envlight.scene_xml("light.exr", up))
    np.testing.assert_allclose(envlight.to_world_up(tmp_path / "light.xml"), up, atol=1e-7)
    emitter = mi.load_file(str(tmp_path / "light.xml")).environment()
    centres = envlight.directions(up)
    si = dr.zeros(mi.SurfaceInteraction3f, len(centres))
    si.wi = -mi.Vector3f(centres.T.astype(np.float32))
    seen = np.array(emitter.eval(si))[0]
    assert seen[texel] == pytest.approx(1.0, abs=1e-5)
    far = [texel + 2, texel - 2, texel + 2 * envlight.WIDTH]
    assert np.abs(seen[far]).max() < 1e-6
    inner = slice(envlight.WIDTH, len(centres) - envlight.WIDTH)   # (a pole's texels are one direction)
    np.testing.assert_array_equal(np.array(envlight.bins(mi.Vector3f(centres.T.astype(np.float32)), up))[inner],
                                  np.arange(len(centres))[inner])
    assert envlight.solid_angles().sum() == pytest.approx(4 * np.pi)


def test_the_samples_give_the_shading_of_a_constant_sky_and_of_its_upper_half():
    """A hard ball: under a constant map of 1, S = 1, S_T = 1 (1 - F over its cosine-weighted
    mean, integrated over the hemisphere) and the coat's R is ``irradiance.coat``'s
    under a constant sky, each point's Fresnel reflectance; under the upper half of the sky alone (texels of rows above the horizon), S =
    (1 + n_z) / 2 (the share of the hemisphere above the horizon, cosine-weighted), on average
    to 1%, each point to 3% on average."""
    ball = Ball(radius=0.6, sigma=50.0)
    r = tracing.FieldRenderer(ball, None, 192, 2.0, 6.0)
    rng = np.random.default_rng(0)
    eye = rng.normal(size=(256, 3))
    eye = 4.0 * eye / np.linalg.norm(eye, axis=1, keepdims=True)
    o, d = mi.Point3f(eye.T.astype(np.float32)), mi.Vector3f((-eye / 4.0).T.astype(np.float32))
    x, n, _ = irradiance.surfaces(r, o, d)
    take = envlight.samples(r, x, n, d)
    idx = dr.arange(mi.UInt32, dr.width(x))
    ones = dr.full(mi.Color3f, 1.0, envlight.WIDTH * envlight.HEIGHT)
    s, t, coat = (np.array(v)[0] for v in envlight.shade(ones, take, idx))
    assert abs(s.mean() - 1.0) < 0.01 and 0.02 < coat.mean() < 0.2
    assert abs(t.mean() - 1.0) < 0.01  # what a coat lets in, over its mean
    sky = np.array(irradiance.coat(r, mi.load_dict({"type": "scene", "e": {"type": "constant"}}), x, n, d))[0]
    assert np.allclose(coat, sky, rtol=1e-3, atol=1e-6)
    upper = (np.arange(envlight.HEIGHT) < envlight.HEIGHT // 2).repeat(envlight.WIDTH).astype(np.float32)
    s_up = np.array(envlight.shade(mi.Color3f(upper, upper, upper), take, idx)[0])[0]
    nz = np.array(n)[2]
    error = s_up - (1 + nz) / 2   # (the quadrature over 16x8 texels)
    assert abs(error.mean()) < 0.01 and np.abs(error).mean() < 0.03
