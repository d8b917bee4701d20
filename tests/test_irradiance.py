"""The light a field's surface receives (``render.irradiance``) against closed forms and an
independent float64 integral of an environment map."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np

from analytic import Ball, SoftBall
from mi_nerf import fields
from mi_nerf.render import irradiance, normals, tracing


def _renderer(field, samples=192):
    return tracing.FieldRenderer(field, None, samples, 2.0, 6.0)


def _camera_rays(n=48, seed=0, radius=4.0):
    rng = np.random.default_rng(seed)
    eye = rng.normal(size=(n, 3))
    eye = radius * eye / np.linalg.norm(eye, axis=1, keepdims=True)
    return mi.Point3f(eye.T.astype(np.float32)), mi.Vector3f((-eye / radius).T.astype(np.float32))


def _constant(value=1.0):
    return mi.load_dict({"type": "scene", "sky": {"type": "constant", "radiance": {"type": "rgb", "value": value}}})


def _sun(direction):
    return mi.load_dict({"type": "scene", "sun": {"type": "directional", "direction": list(direction),
                                                  "irradiance": {"type": "rgb", "value": 1.0}}})


def test_surfaces_lie_on_the_ball_with_its_normals():
    r = _renderer(SoftBall())
    x, n, opacity = irradiance.surfaces(r, *_camera_rays())
    x, n = np.array(x), np.array(n)
    radial = x / np.linalg.norm(x, axis=0)
    assert np.array(opacity).min() > 0.999
    assert np.allclose(np.linalg.norm(x, axis=0), 0.62, atol=0.01)  # where the soft shell turns opaque
    assert np.degrees(np.arccos(np.clip((radial * n).sum(0), -1, 1))).max() < 1.0


def test_a_constant_sky_gives_its_radiance_to_an_unoccluded_surface():
    # A convex ball under L = 1: E = pi L whatever the normal, so S = 1 (its own soft shell
    # shadows it by ~2%; the hard ball shows the estimator itself), and through a clear coat,
    # whose transmittance is normalised to its cosine-weighted mean, S_T = 1 too, from the same
    # samples.
    for field, low in ((Ball(radius=0.6, sigma=50.0), 0.99), (SoftBall(), 0.97)):
        r = _renderer(field)
        x, n, _ = irradiance.surfaces(r, *_camera_rays(256))
        s, t = (np.array(v) for v in irradiance.reflected(r, _constant(), x, n, samples=32, offset=3 * r.step,
                                                           through_coat=True))
        assert low < s.mean() < 1.01, (field.kind, s.mean())
        assert low < t.mean() < 1.01, (field.kind, t.mean())


def test_a_directional_light_gives_cosine_over_pi():
    r = _renderer(SoftBall())
    x, n, _ = irradiance.surfaces(r, *_camera_rays())
    light = np.array([0.3, -0.2, -0.9]) / np.linalg.norm([0.3, -0.2, -0.9])
    s, t = (np.array(v) for v in irradiance.reflected(r, _sun(light), x, n, samples=2, offset=3 * r.step,
                                                       through_coat=True))
    x = np.array(x)
    cos = np.maximum((x / np.linalg.norm(x, axis=0)).T @ -light, 0.0)
    lit = cos > 0.3  # (near the terminator the shell's shadow, and the normals' error, dominate)
    assert np.allclose(s[0][lit], cos[lit] / math.pi, rtol=0.02)
    inside = (1.0 - np.array(mi.fresnel(mi.Float(cos[lit].astype(np.float32)), 1.5)[0])) / (
        1.0 - mi.fresnel_diffuse_reflectance(1.5))  # (1 - F(cos)) / (1 - F_dr)
    assert np.allclose(t[0][lit], inside * cos[lit] / math.pi, rtol=0.02)
    assert np.all(s[0][cos == 0] < 5e-3)  # (the ball's own soft shell, seen from its dark side)


class _TwoBalls(fields.Field):
    """A ball at the origin and a black one above it, a closed form for a shadow."""
    kind = "two"

    def __init__(self):
        super().__init__()
        self.lower, self.upper = SoftBall(radius=0.4), SoftBall(centre=(0.0, 0.0, 1.0), radius=0.3)

    def density(self, x):
        return self.lower.density(x) + self.upper.density(x)

    def __call__(self, x, d):
        # black where the upper ball is: it reflects nothing onto the lower one
        return self.density(x), mi.Color3f(0.5) * dr.select(mi.Vector3f(x).z < 0.6, 1.0, 0.0)


def test_a_surface_in_anothers_shadow_receives_no_light():
    r = _renderer(_TwoBalls())
    top = mi.Point3f(0.0, 0.0, 0.45)  # the lower ball's top, under the upper ball, facing up
    up = mi.Vector3f(0.0, 0.0, 1.0)
    side = mi.Point3f(0.45, 0.0, 0.0)  # its side, lit by the same sun at 45 degrees
    sun = _sun([0.0, 0.0, -1.0])
    assert np.array(irradiance.reflected(r, sun, top, up, samples=4)).max() < 1e-3
    slanted = _sun([-1.0 / math.sqrt(2), 0.0, -1.0 / math.sqrt(2)])
    s = np.array(irradiance.reflected(r, slanted, side, mi.Vector3f(1.0, 0.0, 0.0), samples=4))
    assert np.allclose(s, math.cos(math.radians(45)) / math.pi, rtol=0.01)


def test_an_environment_map_matches_its_float64_integral():
    # A small sky with a bright lobe, integrated over its pixels in float64 (Mitsuba's
    # envmap: equirectangular, +Y up in its own frame, turned here to +Z up).
    h, w = 64, 128
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    theta, phi = v * math.pi, u * 2 * math.pi
    d = np.stack([np.sin(phi) * np.sin(theta), np.cos(theta), -np.cos(phi) * np.sin(theta)], -1)
    rgb = 0.3 + 5.0 * np.exp(-8 * (1 - d @ (np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5]))))
    rgb = np.repeat(rgb[..., None], 3, -1).astype(np.float32)
    turn = mi.ScalarTransform4f().rotate([1, 0, 0], 90)
    light = mi.load_dict({"type": "scene", "sky": {"type": "envmap", "bitmap": mi.Bitmap(rgb), "to_world": turn}})
    r = _renderer(Ball(radius=0.2, centre=(0.0, 0.0, -1.0)))  # a field away from the point
    normal = np.array([0.2, 0.4, 0.9]) / np.linalg.norm([0.2, 0.4, 0.9])
    s = np.array(irradiance.reflected(r, light, mi.Point3f(0.0, 0.0, 0.5), mi.Vector3f(*map(float, normal)), samples=4096))
    world = d @ np.array(turn.matrix)[:3, :3].T
    solid = (2 * math.pi / w) * (math.pi / h) * np.sin(theta)
    reference = (rgb[..., 0] * np.maximum(world @ normal, 0) * solid).sum() / math.pi
    assert abs(s[0, 0] / reference - 1) < 0.02


def test_the_estimators_mean_over_seeds_is_their_high_sample_value():
    # Under a sky with a bright lobe and a sun, beside a ball that shadows part of the sky:
    # the mean of 16 seeds' estimates (4 directions each) against one of 2 048 directions,
    # within 4 standard errors.
    sky = np.full((16, 32, 3), 0.4, np.float32)
    sky[3:5, 8:11] = 40.0
    light = mi.load_dict({"type": "scene", "sky": {"type": "envmap", "bitmap": mi.Bitmap(sky),
                                                   "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], 90)},
                          "sun": {"type": "directional", "direction": [0.3, 0.2, -0.9],
                                  "irradiance": {"type": "rgb", "value": 1.5}}})
    r = _renderer(_TwoBalls())
    x = mi.Point3f([0.6, 0.45, 0.0], [0.0, 0.0, 0.45], [0.0, 0.0, 0.0])
    n = mi.Vector3f([1.0, 0.7071, 0.0], [0.0, 0.0, 0.7071], [0.0, 0.0, 0.7071])
    runs = np.stack([np.array(irradiance.reflected(r, light, x, n, samples=4, seed=seed)) for seed in range(16)])
    reference = np.array(irradiance.reflected(r, light, x, n, samples=2048, seed=99))
    error = runs.std(0) / math.sqrt(len(runs))
    assert np.all(np.abs(runs.mean(0) - reference) <= 4 * error + 2e-3), (runs.mean(0), reference, error)


def test_the_coat_reflects_the_sky_in_the_mirror_direction_and_no_sun():
    # A hard ball under a constant sky of 0.7 and a sun: R = F(n . -view) 0.7 where the mirror
    # direction leaves the ball (a convex surface sees the sky there); the sun, a delta, is
    # reflected in no camera's direction; a view from behind the surface reflects nothing.
    light = mi.load_dict({"type": "scene", "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.7}},
                          "sun": {"type": "directional", "direction": [0.3, 0.2, -0.9],
                                  "irradiance": {"type": "rgb", "value": 5.0}}})
    r = _renderer(Ball(radius=0.6, sigma=50.0))
    o, d = _camera_rays(64, seed=2)
    x, n, _ = irradiance.surfaces(r, o, d)
    coat = np.array(irradiance.coat(r, light, x, n, d))
    cos = -np.sum(np.array(n) * np.array(d), 0)
    fresnel = np.array(mi.fresnel(mi.Float(cos.astype(np.float32)), 1.5)[0])
    assert np.allclose(coat, 0.7 * fresnel[None], rtol=1e-3, atol=1e-6)
    assert np.all(np.array(irradiance.coat(r, light, x, n, -d)) == 0)


class _Block(fields.Field):
    """A dense block x in [0, 1], y in [-1, 0], |z| <= 1: a face x = 0 with an edge at y = 0."""
    kind = "block"

    def density(self, x):
        inside = (x.x >= 0.0) & (x.x <= 1.0) & (x.y >= -1.0) & (x.y <= 0.0) & (dr.abs(x.z) <= 1.0)
        return dr.select(inside, mi.Float(500.0), 0.0)

    def __call__(self, x, d):
        return self.density(x), mi.Color3f(0.5) + 0.0 * x.x


def test_normals_beside_an_edge_come_from_the_probes_that_hit():
    """Rays meeting the face x = 0 within a probe's offset of its edge: the outer probe passes
    the edge, and the normal, from the probes that hit and the ray's own point, is the face's
    (-1, 0, 0) to 1 degree (-grad sigma there leans 45 degrees toward the edge)."""
    r = _renderer(_Block())
    eps = normals.EPS_STEPS * r.step
    yy, zz = (a.ravel().astype(np.float32) for a in np.meshgrid(np.linspace(-0.8, -0.2, 8) * eps,
                                                                np.linspace(-0.5, 0.5, 8)))
    o = mi.Point3f(np.full_like(yy, -4.0), yy, zz)
    d = mi.Vector3f(1.0, 0.0, 0.0) + dr.zeros(mi.Vector3f, len(yy))
    _, n, opacity = irradiance.surfaces(r, o, d)
    n = np.array(n)
    assert np.array(opacity).min() > 0.99
    assert np.degrees(np.arccos(np.clip(-n[0], -1, 1))).max() < 1.0, n[:, :4]


def test_normals_beside_a_crease_come_from_the_half_ring_on_the_rays_face():
    """Rays at 45 degrees to both faces of the block's edge (x = 0 and y = 0) meeting the face x
    = 0 within a ring's radius of the edge: the probes beyond it land on the face y = 0, all of
    them hit, and the normal is still the face's (-1, 0, 0) to 2 degrees, where a plane through
    every probe (the fallback's fit alone) leans more than 5 degrees toward the other face."""
    r = _renderer(_Block())
    eps = normals.EPS_STEPS * r.step
    ss, zz = (a.ravel().astype(np.float32) for a in np.meshgrid(np.linspace(0.3, 0.9, 4) * eps,
                                                                np.linspace(-0.5, 0.5, 4)))
    d = np.array([1.0, -1.0, 0.0], np.float32) / np.sqrt(2.0)
    p = np.stack([np.zeros_like(ss), -ss, zz], 1)
    o = mi.Point3f((p - 4.0 * d).T)
    d = mi.Vector3f(d) + dr.zeros(mi.Vector3f, len(ss))
    _, n, opacity = irradiance.surfaces(r, o, d)
    assert np.array(opacity).min() > 0.99
    error = np.degrees(np.arccos(np.clip(-np.array(n)[0], -1, 1)))
    assert error.max() < 2.0, error
    plane, normals._plane = normals._plane, lambda offsets, depth, seen: (
        *normals._all_hits(offsets, depth, seen)[1:], dr.full(mi.Bool, True, dr.width(depth[0])))
    try:
        _, tilted, _ = irradiance.surfaces(r, o, d)
    finally:
        normals._plane = plane
    assert np.degrees(np.arccos(np.clip(-np.array(tilted)[0], -1, 1))).max() > 5.0


def test_the_best_half_ring_is_the_plane_of_the_rays_face():
    # Depths on two planes, the ray's point and the ring's probes 5, 6, 7, 0, 1 on one, the
    # others on a second: that half-ring's plane exactly, where the fit to all of them is not.
    offsets = normals.OFFSETS
    a, b, c = np.float32([0.3, -1.2]), np.float32([0.5, 0.7]), 1.5
    ours = {5, 6, 7, 0, 1, len(offsets) - 1}
    depth = [mi.Float(c + a * u + b * v) if j in ours else mi.Float(c + 2.0 + 0.0 * a - 3.0 * u)
             for j, (u, v) in enumerate(offsets)]
    seen = [mi.Bool(np.full(2, True)) for _ in offsets]
    fa, fb, fitted = normals._plane(offsets, depth, seen)
    assert np.allclose(np.array(fa), a, atol=1e-4) and np.allclose(np.array(fb), b, atol=1e-4)
    assert np.all(np.array(fitted))
    assert not np.allclose(np.array(normals._all_hits(offsets, depth, seen)[1]), a, atol=1e-2)


def test_the_probes_plane_is_fitted_exactly_and_ignores_the_probes_that_missed():
    # Depths on a plane h = c + a u + b v are fitted exactly (every pass: no residuals); a
    # probe that missed weighs nothing whatever its depth; under three hits there is no fit.
    offsets = normals.OFFSETS
    a, b, c = np.array([0.3, -1.2, 2.0], np.float32), np.array([0.5, 0.0, -0.7], np.float32), 1.5
    depth = [mi.Float(c + a * u + b * v) for u, v in offsets]
    missed = {1, 2, 5}
    depth = [mi.Float(np.float32(40.0) + 0 * a) if j in missed else h for j, h in enumerate(depth)]
    seen = [mi.Bool(np.full(3, j not in missed)) for j in range(len(offsets))]
    fa, fb, fitted = normals._plane(offsets, depth, seen)
    assert np.allclose(np.array(fa), a, atol=1e-4) and np.allclose(np.array(fb), b, atol=1e-4)
    assert np.all(np.array(fitted))
    few = [mi.Bool(np.full(3, j in (0, 3))) for j in range(len(offsets))]
    assert not np.any(np.array(normals._plane(offsets, depth, few)[2]))
