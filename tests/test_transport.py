"""The field in the light transport (``transport="path"``): transmittance along shadow rays
against a closed form, the shadow of a dense ball against a Mitsuba sphere's, the field in a
mirror against a direct view from the mirrored camera, agreeing estimators, gradients against
finite differences, the lit field against Mitsuba's homogeneous medium, and the parameters'
errors."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import Ball, Slab
from mi_nerf import fields
from mi_nerf.data import cameras
from mi_nerf.data.frame import Frame
from mi_nerf.render import occupancy, tracing, transport
from mi_nerf.render.placement import Placement
from mi_nerf.render.srgb import srgb_to_linear
from mi_nerf.train.metrics import psnr

W = H = 32


def test_transmittance_through_a_slab_is_the_closed_form():
    """exp(-sigma (b - a)) through the whole slab, exp(-sigma (t - a)) part of the way, 1 before
    it and for rays that carry no field (a negative end); to 1e-4, through the occupancy grid
    and without one."""
    slab = Slab(sigma=2.0, a=-0.5, b=0.5)
    n = 4
    o = mi.Point3f(-3.0, np.linspace(-0.4, 0.4, n).astype(np.float32), 0.1)
    d = mi.Vector3f(1.0, 0.0, 0.0)
    ends = [10.0, 3.0, 2.5, -1.0]     # past the slab, half-way through it, at its face, none
    expected = [np.exp(-2.0), np.exp(-1.0), 1.0, 1.0]
    for grid in (occupancy.OccupancyGrid(1.5, 8), None):
        # dt = 4 / 400 = 0.01: the box's chord from x = -1.5 puts the slab's faces on bin edges
        r = tracing.FieldRenderer(slab, grid, 400, 2.0, 6.0, placement=Placement(None, Frame.identity()))
        t = r.transmittance(o, d, mi.Float(ends)).numpy()
        np.testing.assert_allclose(t, expected, atol=1e-4)


def ball_grid(centre, radius, resolution: int = 16):
    """An occupancy grid whose occupied cells are those that a ball overlaps."""
    grid = occupancy.OccupancyGrid(1.5, resolution)
    c = (np.arange(resolution) + 0.5) * (3.0 / resolution) - 1.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    distance = np.sqrt((x - centre[0]) ** 2 + (y - centre[1]) ** 2 + (z - centre[2]) ** 2)
    grid.occupied = mi.Bool((distance < radius + np.sqrt(3) * 1.5 / resolution).reshape(-1))
    return grid


def _floor_scene(light: dict, integrator: dict, sphere=None, size: int = W):
    """A grey floor at z = 0 seen from above, lit by ``light``; the camera sees the floor only
    (the ball at the origin lies outside its view)."""
    eye = np.array([2.4, 0.0, 3.0])
    scene = {"type": "scene", "integrator": integrator,
             "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye, (2.4, 0.0, 0.0), (0, 1, 0)), size, size,
                                                       0.9),
             "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(6.0),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
             "light": light}
    if sphere is not None:
        scene["ball"] = {"type": "sphere", "center": list(sphere[0]), "radius": sphere[1],
                         "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}}}
    return mi.load_dict(scene)


# Low lights to the ball's left: its shadow falls to the right, in the camera's view.
LIGHTS = {
    "point": {"type": "point", "position": [-2.0, 0.0, 1.5], "intensity": {"type": "rgb", "value": 20.0}},
    "directional": {"type": "directional", "direction": [1.0, 0.0, -0.35], "irradiance": {"type": "rgb", "value": 2.0}},
    "area": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([-2.0, 0.0, 1.5])
             @ mi.ScalarTransform4f().rotate([0, 1, 0], 90) @ mi.ScalarTransform4f().scale(0.15),
             "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 200.0}}},
}
# A large light above the floor, for the estimators' comparison (BSDF sampling finds it often).
ABOVE = {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([1.6, 0.0, 3.2])
         @ mi.ScalarTransform4f().rotate([1, 0, 0], 180), "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 2.0}}}


@pytest.mark.parametrize("light", sorted(LIGHTS))
def test_a_dense_ball_casts_the_shadow_of_a_sphere(light):
    """The floor under a black field ball of density 400 (opaque to 1e-10 through all but its
    very rim) and under a black Mitsuba sphere of the same radius: shadow masks IoU >= 0.98,
    the floor >= 35 dB (peak: the lit floor's brightest pixel). (A coloured field would also
    light the floor: it emits.)"""
    centre, radius, size, spp = (0.0, 0.0, 0.8), 0.5, 64, 64
    field_scene = _floor_scene(LIGHTS[light], {"type": "nerf", "transport": "path", "max_depth": 2, "jitter": True,
                                               "samples": 64}, size=size)
    field_scene.integrator().field = Ball(centre, radius, sigma=400.0, rgb=(0.0, 0.0, 0.0))
    field_scene.integrator().grid = ball_grid(centre, radius)
    a = np.array(mi.render(field_scene, spp=spp))[..., :3]
    b = np.array(mi.render(_floor_scene(LIGHTS[light], {"type": "path", "max_depth": 2}, (centre, radius), size),
                           spp=spp))[..., :3]
    lit = np.array(mi.render(_floor_scene(LIGHTS[light], {"type": "path", "max_depth": 2}, size=size),
                             spp=spp))[..., :3]
    shadow_a, shadow_b = a.mean(-1) < 0.5 * lit.mean(-1), b.mean(-1) < 0.5 * lit.mean(-1)
    assert shadow_b.sum() > 20, "the sphere casts a shadow in view"
    iou = (shadow_a & shadow_b).sum() / (shadow_a | shadow_b).sum()
    assert iou >= 0.98, iou
    peak = lit.max()
    assert psnr(a / peak, b / peak) >= 35.0


def test_the_field_in_a_mirror_is_the_view_from_the_mirrored_camera():
    """A ball behind the camera, seen in a mirror at y = 3, equals (flipped left to right) the
    camera transport's view of it from the camera mirrored in that plane: >= 35 dB."""
    ball = Ball((0.2, 0.0, 0.1), 0.6, sigma=30.0, rgb=(0.9, 0.4, 0.1))
    mirror = {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0.0, 3.0, 0.0])
              @ mi.ScalarTransform4f().rotate([1, 0, 0], 90) @ mi.ScalarTransform4f().scale(3.0),
              "bsdf": {"type": "conductor"}}

    def render(eye, target, integrator, shapes):
        scene = mi.load_dict({"type": "scene", "integrator": integrator, **shapes,
                              "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye, target), W, H, 0.7)})
        scene.integrator().field, scene.integrator().grid = ball, None
        return np.array(mi.render(scene, spp=1))[..., :3]

    seen = render((0.0, 2.0, 0.0), (0.0, 3.0, 0.0),
                  {"type": "nerf", "transport": "path", "max_depth": 2, "background": [0, 0, 0]}, {"mirror": mirror})
    direct = render((0.0, 4.0, 0.0), (0.0, 0.0, 0.0),
                    {"type": "nerf", "background": [0, 0, 0], "to_world": mi.ScalarTransform4f()}, {})
    assert direct.max() > 0.3, "the ball is in view"
    assert psnr(np.clip(seen[:, ::-1], 0, 1), np.clip(direct, 0, 1)) >= 35.0


def test_mis_weights_are_the_power_heuristic_and_finite():
    """pdf_a^2 / (pdf_a^2 + pdf_b^2) against float64; 0 for a zero or an infinite pdf_a (the
    latter made NaN estimates, 3 in 4 million paths of the showcase: a path on the area light
    sampling that light's own plane)."""
    a = np.array([0.5, 2.0, 1e-3, 0.0, np.inf, np.inf], np.float32)
    b = np.array([1.5, 0.0, 1e3, 0.0, 1.0, np.inf], np.float32)
    w = transport.mis_weight(mi.Float(a), mi.Float(b)).numpy()
    expected = [0.25 / 2.5, 1.0, 1e-6 / (1e-6 + 1e6), 0.0, 0.0, 0.0]
    np.testing.assert_allclose(w, expected, rtol=1e-5)


def test_light_sampling_bsdf_sampling_and_mis_agree():
    """The floor's radiance under a large area light, under a half-transparent field ball
    (casting a soft shadow): the estimates by next-event estimation alone, BSDF
    sampling alone and both weighted agree within four standard errors, pixel by pixel and
    over the image."""
    size, spp = 16, 256
    scene = _floor_scene(ABOVE, {"type": "nerf", "transport": "path", "max_depth": 2}, size=size)
    integrator = scene.integrator()
    integrator.field = Ball((1.0, 0.0, 1.0), 0.5, sigma=3.0)
    integrator.grid = ball_grid((1.0, 0.0, 1.0), 0.5)
    sensor = scene.sensors()[0]
    means = {}
    for strategies in ("light", "bsdf", "mis"):
        sampler, _ = integrator.prepare(sensor, 3, spp)
        ray, _, _, clip = tracing.camera_rays(sensor, sampler, True)
        start = mi.Ray3f(ray.o + ray.d * clip, ray.d, ray.time, ray.wavelengths)
        radiance, _, _ = transport.render_paths(integrator.renderer, scene, sampler, start, 3, 2, strategies)
        per_pixel = radiance.x.numpy().reshape(size * size, spp)
        means[strategies] = (per_pixel.mean(1), per_pixel.std(1) / np.sqrt(spp))
    for a in ("light", "bsdf"):
        m, e = means[a]
        m_ref, e_ref = means["mis"]
        band = 4.0 * np.sqrt(e ** 2 + e_ref ** 2) + 1e-3
        assert np.mean(np.abs(m - m_ref) <= band) >= 0.98, a
        assert abs(m.mean() - m_ref.mean()) <= 4.0 * np.sqrt((e ** 2).mean() / m.size + (e_ref ** 2).mean() / m.size) + 1e-4


class Tinted(fields.Field):
    """A ball whose density and colour are parameters: (sigma, r, g, b)."""
    kind = "tinted"

    def __init__(self, sigma=8.0, rgb=(0.6, 0.3, 0.2)):
        super().__init__()
        self.params["theta"] = mi.TensorXf(np.array([sigma, *rgb], np.float32))

    def __call__(self, x, d):
        theta = self.params["theta"].array
        inside = dr.squared_norm(mi.Vector3f(x) - mi.Vector3f(0.2, 0.0, 0.1)) < 0.36
        sigma = dr.select(inside, dr.gather(mi.Float, theta, 0), 0.0)
        return sigma, mi.Color3f(*(dr.gather(mi.Float, theta, k) for k in (1, 2, 3))) + dr.zeros(mi.Color3f, dr.width(x))


def test_gradients_of_a_field_seen_only_in_a_mirror_match_finite_differences():
    """mi.render + dr.backward in path mode reach the field's parameters through the mirror's
    segment: the gradient of the image's sum with respect to density and colour against
    central differences (relative 2%)."""
    mirror = {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0.0, 3.0, 0.0])
              @ mi.ScalarTransform4f().rotate([1, 0, 0], 90) @ mi.ScalarTransform4f().scale(3.0),
              "bsdf": {"type": "conductor"}}
    scene = mi.load_dict({"type": "scene", "mirror": mirror,
                          "integrator": {"type": "nerf", "transport": "path", "max_depth": 2, "background": [0, 0, 0]},
                          "sensor": cameras.perspective_sensor_dict(cameras.look_at((0.0, 2.0, 0.0), (0.0, 3.0, 0.0)),
                                                                    16, 16, 0.7)})
    integrator = scene.integrator()
    integrator.field, integrator.grid = Tinted(), None
    params = mi.traverse(integrator)
    theta = np.array(params["theta"].numpy(), np.float64)
    dr.enable_grad(params["theta"])
    params.update()
    image = mi.render(scene, params, spp=1)
    dr.backward(dr.sum(image[..., :3], axis=None))
    grad = np.array(dr.grad(params["theta"]).numpy(), np.float64)

    def total(values):
        integrator.field.params["theta"] = mi.TensorXf(values.astype(np.float32))
        return float(np.array(mi.render(scene, spp=1))[..., :3].astype(np.float64).sum())
    for k, eps in ((0, 0.5), (1, 0.02), (3, 0.02)):
        step = np.zeros(4)
        step[k] = eps
        fd = (total(theta + step) - total(theta - step)) / (2 * eps)
        assert grad[k] == pytest.approx(fd, rel=0.02), (k, grad[k], fd)


def _lit_scene(integrator: dict, ball=None, size: int = W):
    """A ball (a Mitsuba sphere holding a homogeneous medium, where ``ball`` = (centre, radius,
    sigma_t, albedo)) on a grey floor under an orange point light, half of it in the shadow of
    a black plate."""
    scene = {"type": "scene", "integrator": integrator,
             "sensor": cameras.perspective_sensor_dict(cameras.look_at((3.0, -1.0, 1.6), (0, 0, 0.6), (0, 0, 1)),
                                                       size, size, 0.8),
             "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(4.0),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}},
             "light": {"type": "point", "position": [0.5, -2.0, 2.5],
                       "intensity": {"type": "rgb", "value": [30.0, 20.0, 10.0]}},
             "plate": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0.6, -1.0, 1.6])
                       @ mi.ScalarTransform4f().rotate([1, 0, 0], 60) @ mi.ScalarTransform4f().scale(0.35),
                       "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}}}}
    if ball is not None:
        centre, radius, sigma, albedo = ball
        scene["ball"] = {"type": "sphere", "center": list(centre), "radius": radius, "bsdf": {"type": "null"},
                         "interior": {"type": "homogeneous", "sigma_t": sigma, "phase": {"type": "isotropic"},
                                      "albedo": {"type": "rgb", "value": albedo}}}
    return mi.load_dict(scene)


def test_a_lit_field_is_mitsubas_homogeneous_medium():
    """A ``lit`` field ball of density 4 and sRGB colour c against Mitsuba's ``volpath`` through
    a sphere of a homogeneous medium (sigma_t 4, albedo srgb_to_linear(c), isotropic), four
    vertices, under a coloured light with half the ball in a plate's shadow: the ball's mean
    within 2% per channel, its shadowed half within 4%, the image's 4x4 blocks >= 58 dB
    (peak: the brightest pixel). (A density 10% off gives 4-8% and 54 dB.)"""
    centre, radius, sigma, rgb, size, spp = (0.0, 0.0, 0.7), 0.6, 4.0, (0.9, 0.6, 0.3), 32, 256
    albedo = np.array(srgb_to_linear(mi.Color3f(rgb))).ravel().tolist()
    scene = _lit_scene({"type": "nerf", "transport": "path", "appearance": "lit", "phase": "isotropic",
                        "max_depth": 4, "jitter": True, "samples": 128}, size=size)
    scene.integrator().field = Ball(centre, radius, sigma=sigma, rgb=rgb)
    scene.integrator().grid = ball_grid(centre, radius)
    a = np.array(mi.render(scene, spp=spp))[..., :3]
    b = np.array(mi.render(_lit_scene({"type": "volpath", "max_depth": 4}, (centre, radius, sigma, albedo), size),
                           spp=spp))[..., :3]
    floor = np.array(mi.render(_lit_scene({"type": "path", "max_depth": 4}, size=size), spp=64))[..., :3]
    ball = np.abs(b - floor).mean(-1) > 0.02
    dark = ball & (b.mean(-1) < np.median(b[ball].mean(-1)))
    assert ball.sum() > 100 and b[ball & ~dark].mean() > 3 * b[dark].mean(), "the ball is in view, half shadowed"
    np.testing.assert_allclose(a[ball].mean(0), b[ball].mean(0), rtol=0.02)
    np.testing.assert_allclose(a[dark].mean(0), b[dark].mean(0), rtol=0.04)

    def blocks(x):
        return x.reshape(size // 4, 4, size // 4, 4, 3).mean((1, 3))
    assert psnr(blocks(a) / b.max(), blocks(b) / b.max()) >= 58.0


@pytest.mark.parametrize("light_deg, view_deg, placed", [(0.0, 30.0, False), (60.0, 0.0, False), (45.0, -50.0, False),
                                                         (45.0, -50.0, True)])
def test_a_dense_lit_slab_with_the_diffuse_phase_is_a_lambertian_surface(light_deg, view_deg, placed):
    """Single scattering (two vertices) off a dense slab's face (density 10^4, opaque within
    a step) under a directional light of irradiance E at angle theta_l to the face's normal,
    with the diffuse phase: the face's radiance is Lambert's, srgb_to_linear(c) E cos(theta_l)
    / pi, from every view angle, to 0.2% (the normal from the density's gradient, the vertex
    lifted out of the slab: no self-shadowing); the same with the slab, the camera and the
    light moved, turned and scaled by to_world. (An isotropic medium gives
    a E / (4 pi) cos_l / (cos_l + cos_v) in single scattering: 5-7.5x less here.)"""
    theta_l, theta_v, irradiance = np.radians(light_deg), np.radians(view_deg), 3.0
    to_world = (mi.ScalarTransform4f().translate([0.3, 0.2, -0.1]) @ mi.ScalarTransform4f().rotate([0, 0, 1], 30.0)
                @ mi.ScalarTransform4f().scale(1.5)) if placed else mi.ScalarTransform4f()
    m = np.array(to_world.matrix, np.float64)
    face = np.array([-0.5, 0.0, 0.0])
    eye = face + 3.0 * np.array([-np.cos(theta_v), np.sin(theta_v), 0.0])
    face, eye = (m[:3, :3] @ v + m[:3, 3] for v in (face, eye))
    up = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
    sun = m[:3, :3] @ np.array([np.cos(theta_l), -np.sin(theta_l), 0.0])
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "nerf", "transport": "path", "appearance": "lit", "max_depth": 2,
                                        "to_world": to_world},
        "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye, face, up), 8, 8, np.radians(4.0)),
        "sun": {"type": "directional", "direction": (sun / np.linalg.norm(sun)).tolist(),
                "irradiance": {"type": "rgb", "value": irradiance}}})
    slab = Slab(sigma=1e4, a=-0.5, b=0.5)
    scene.integrator().field, scene.integrator().grid = slab, None
    image = np.array(mi.render(scene, spp=32), np.float64)[..., :3]
    albedo = np.array(srgb_to_linear(mi.Color3f(slab.color))).ravel()
    expected = albedo * irradiance * np.cos(theta_l) / np.pi
    np.testing.assert_allclose(image.reshape(-1, 3), np.broadcast_to(expected, (64, 3)), rtol=2e-3)


def test_gradients_of_a_lit_fields_colour_match_finite_differences():
    """``lit``: mi.render + dr.backward reach the albedo (the field's colour) through every
    scattering event; against central differences (relative 2%), the same seed for both."""
    scene = _lit_scene({"type": "nerf", "transport": "path", "appearance": "lit", "max_depth": 3}, size=16)
    integrator = scene.integrator()
    integrator.field, integrator.grid = Tinted(sigma=3.0), None
    params = mi.traverse(integrator)
    theta = np.array(params["theta"].numpy(), np.float64)
    dr.enable_grad(params["theta"])
    params.update()
    image = mi.render(scene, params, spp=4, seed=1, seed_grad=2)  # the gradient from the paths of seed 2
    dr.backward(dr.sum(image[..., :3], axis=None))
    grad = np.array(dr.grad(params["theta"]).numpy(), np.float64)

    def total(values):
        integrator.field.params["theta"] = mi.TensorXf(values.astype(np.float32))
        return float(np.array(mi.render(scene, spp=4, seed=2))[..., :3].astype(np.float64).sum())
    for k in (1, 2, 3):
        step = np.zeros(4)
        step[k] = 0.02
        fd = (total(theta + step) - total(theta - step)) / 0.04
        assert fd > 0 and grad[k] == pytest.approx(fd, rel=0.02), (k, grad[k], fd)


def _slab_shift(thickness: float, tilt: float, ior: float) -> float:
    """Float64 reference: the lateral offset (along x) of a ray travelling along -z after a
    parallel glass slab whose normal is tilted by ``tilt`` from z about y, traced by Snell's
    law through both faces."""
    n = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    d = np.array([0.0, 0.0, -1.0])

    def refract(d, n, eta):  # n faces against d
        c = -d @ n
        return eta * d + (eta * c - np.sqrt(1.0 - eta ** 2 * (1.0 - c ** 2))) * n
    inside = refract(d, n, 1.0 / ior)
    exit_point = (thickness / -(inside @ n)) * inside  # from the entry point, across the slab
    out = refract(inside, n, ior)
    assert np.allclose(out, d)
    straight = (thickness / -(d @ n)) * d  # where the unbent ray meets the far face
    offset = exit_point - straight
    return offset[0] - offset[2] * d[0] / d[2]  # moved along the ray to a common plane


def test_the_field_through_a_glass_slab_shifts_by_snells_law():
    """A ball field seen by an orthographic camera through a parallel glass slab (thickness
    0.5, tilted 40 degrees, ior 1.5): its image's centroid moves against the float64 reference's
    lateral offset of the rays, by its length to 2% (4.5 pixels here; 32 pixels per world unit, the film's direction
    along x from the ball moved by 0.2)."""
    size, thickness, tilt, ior = 64, 0.5, np.radians(40.0), 1.5
    sensor = {"type": "orthographic", "to_world": mi.ScalarTransform4f().look_at([0, 0, 3], [0, 0, 0], [0, 1, 0]),
              "film": {"type": "hdrfilm", "width": size, "height": size, "pixel_format": "rgb",
                       "rfilter": {"type": "box"}}}
    slab = {"type": "cube", "bsdf": {"type": "dielectric", "int_ior": ior, "ext_ior": 1.0},
            "to_world": mi.ScalarTransform4f().translate([0, 0, 1.5]) @ mi.ScalarTransform4f().rotate(
                [0, 1, 0], float(np.degrees(tilt))) @ mi.ScalarTransform4f().scale([2.0, 2.0, thickness / 2])}

    def centroid(x0: float, shapes):
        scene = mi.load_dict({"type": "scene", "sensor": sensor, **shapes,
                              "integrator": {"type": "nerf", "transport": "path", "max_depth": 3, "jitter": True,
                                             "background": [0, 0, 0]}})
        integrator = scene.integrator()
        integrator.field = Ball((x0, 0.0, 0.0), 0.3, sigma=50.0, rgb=(0.9, 0.5, 0.2))
        integrator.grid = ball_grid((x0, 0.0, 0.0), 0.3)
        weight = np.array(mi.render(scene, spp=16), np.float64)[..., :3].sum(-1).sum(0)
        return (weight * np.arange(size)).sum() / weight.sum()  # in pixels, left to right
    direct = centroid(0.0, {})
    moved = (centroid(0.2, {}) - direct) / 0.2  # pixels per world unit along x (signed)
    assert abs(abs(moved) - size / 2) < 0.5, moved
    shift = (centroid(0.0, {"slab": slab}) - direct) / np.copysign(size / 2, moved)
    expected = _slab_shift(thickness, tilt, ior)
    assert abs(expected) * size / 2 > 3.0, "a shift of several pixels"
    # A pixel's ray is moved by the offset, so it meets the ball where the ball is seen moved back.
    assert shift == pytest.approx(-expected, rel=0.02), (shift, expected)


def test_a_lit_field_needs_emitters():
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "nerf", "transport": "path", "appearance": "lit"},
                          "sensor": cameras.perspective_sensor_dict(cameras.look_at((0, 4, 0), (0, 0, 0)), 4, 4, 0.7)})
    with pytest.raises(Exception) as raised:
        mi.render(scene, spp=1)
    causes = [raised.value]
    while causes[-1].__cause__ is not None:  # (mi.render wraps the integrator's error)
        causes.append(causes[-1].__cause__)
    assert any("appearance 'lit' needs a scene with emitters" in str(e) for e in causes), causes


@pytest.mark.parametrize("props, message", [
    ({"transport": "both"}, "transport must be one of camera, path"),
    ({"transport": "path", "max_depth": 0}, "max_depth must be at least 1"),
    ({"transport": "path", "appearance": "glow"}, "appearance must be one of emissive, lit"),
    ({"transport": "path", "appearance": "lit", "phase": "hg"}, "phase must be one of diffuse, isotropic"),
    ({"appearance": "lit", "phase": "isotropic"}, "appearance='lit', phase='isotropic' apply to transport 'path' only"),
])
def test_bad_transport_parameters_are_named(props, message):
    with pytest.raises(Exception, match=message):
        mi.load_dict({"type": "nerf", **props})
