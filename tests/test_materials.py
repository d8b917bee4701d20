"""What a surface is made of, learned under the light its photos were taken in
(``train.materials``), and the field's materials in the integrator and its checkpoint."""
import math

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import Slab, SoftBall
from mi_nerf import data
from mi_nerf.data import cameras, images
from mi_nerf.errors import InputError
from mi_nerf.fields.material import MaterialField
from mi_nerf.render import envlight, tracing
from mi_nerf.render.srgb import luminance
from mi_nerf.train import checkpoint, materials

ALBEDO = (0.7, 0.4, 0.2)
RES = 32
LIGHTS = {
    "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
    "sun": {"type": "directional", "direction": [-0.3, -0.4, -0.85], "irradiance": {"type": "rgb", "value": 3.0}},
}


def _photos(emitter, views=12):
    """A diffuse ball of ``ALBEDO`` (radius 0.6) photographed under ``emitter``: a training split."""
    return _photos_of({"light": emitter}, views)


def _photos_of(emitters, views=12):
    """The same under the ``emitters`` (a dict of scene entries)."""
    rng = np.random.default_rng(5)
    poses = np.stack([cameras.look_at(4.0 * v / np.linalg.norm(v)) for v in rng.normal(size=(views, 3))])
    scene = mi.load_dict({"type": "scene", "ball": {"type": "sphere", "radius": 0.6,
                                                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": ALBEDO}}},
                          **emitters, "integrator": {"type": "path", "max_depth": 2, "hide_emitters": True}})
    shots = []
    for c2w in poses:
        sensor = mi.load_dict(cameras.perspective_sensor_dict(c2w, RES, RES, 0.69, spp=256))
        rgba = np.array(mi.render(scene, sensor=sensor, seed=len(shots)), np.float64)
        alpha = np.clip(rgba[..., 3:], 0, 1)
        straight = rgba[..., :3] / np.maximum(alpha, 1e-6)
        shots.append((images.linear_to_srgb(straight) * alpha + (1 - alpha), alpha[..., 0]))
    return data.Split(images=np.stack([s[0] for s in shots]).astype(np.float32),
                      alpha=np.stack([s[1] for s in shots]).astype(np.float32), poses=poses, camera_angle_x=0.69)


def _renderer():
    return tracing.FieldRenderer(SoftBall(radius=0.592, sigma=1000.0, width=0.004), None, 384, 2.0, 6.0)


@pytest.mark.slow  # (a fit: an end-to-end training of the materials)
@pytest.mark.parametrize("name", sorted(LIGHTS))
def test_a_ball_of_known_albedo_recovers_it(name):
    split = _photos(LIGHTS[name])
    renderer = _renderer()
    light = mi.load_dict({"type": "scene", "light": LIGHTS[name]})
    targets = materials.surface_targets(renderer, light, split, points=4096, samples=64)
    material = MaterialField(bound=1.5)
    materials.fit_albedo(material, targets, 0.0, progress=False, steps=400)
    a, k = (np.array(v) for v in material.evaluate(targets["x"]))
    # Where the light is not grazing (cos > ~0.5: the sun's dark side says nothing, and toward its terminator
    # the field's soft shell shadows itself: the albedo there is a few % high)
    lit = np.array(targets["shading"]).mean(0) > 0.5
    assert np.allclose(np.median(a[:, lit], axis=1), ALBEDO, rtol=0.02), np.median(a[:, lit], axis=1)
    assert np.median(k[lit]) < 0.05  # a matte ball: no coat


def test_materials_round_trip_through_a_checkpoint(field_run, tmp_path):
    path = tmp_path / "c.npz"
    path.write_bytes((field_run / "checkpoint.npz").read_bytes())
    assert checkpoint.load_materials(path) is None
    material = MaterialField(bound=1.5, seed=3)
    checkpoint.save_materials(path, material, {"points": 7})
    back = checkpoint.load_materials(path)
    for name, value in material.params.items():
        np.testing.assert_array_equal(back.params[name].numpy(), value.numpy())
    assert checkpoint.read(path)[0]["materials"]["info"] == {"points": 7}
    checkpoint.load(path)  # the field itself still loads


POSE = cameras.look_at([0.0, -4.0, 1.0])


def _nerf_scene(ckpt, **params):
    sensor = cameras.perspective_sensor_dict(POSE, 24, 24, 0.69)
    return mi.load_dict({"type": "scene", "sensor": sensor, "light": LIGHTS["sky"],
                         "integrator": {"type": "nerf", "checkpoint": str(ckpt), **params}})


def test_the_integrator_refuses_what_it_cannot_render(field_run):
    ckpt = field_run / "checkpoint.npz"
    with pytest.raises(Exception, match="aovs 'albedo' needs learned materials, and checkpoint .* has none"):
        _nerf_scene(ckpt, aovs="albedo")
    with pytest.raises(Exception, match="appearance='lit' apply to transport 'path' only"):
        _nerf_scene(ckpt, appearance="lit")


def test_the_albedo_and_normal_aovs_are_the_materials_at_the_expected_surface(field_run, tmp_path):
    path = tmp_path / "c.npz"
    path.write_bytes((field_run / "checkpoint.npz").read_bytes())
    material = MaterialField(bound=1.5, seed=2)
    checkpoint.save_materials(path, material, {})
    aovs = ["depth", "opacity", "albedo", "normals"]
    layers = _render_layers(_nerf_scene(path, aovs=",".join(aovs)), aovs)
    depth, opacity, albedo, normal = (layers[k] for k in ("depth", "opacity", "albedo", "normals"))
    shows = opacity[..., 0] > 0.5
    assert shows.sum() > 20
    # The camera's rays through the pixel centres, to the expected surface depth / opacity:
    ys, xs = np.mgrid[0:24, 0:24]
    o, d = cameras.rays(cameras.flatten_poses([POSE]), cameras.flatten_intrinsics(cameras.pinhole(24, 24, 0.69)),
                        mi.UInt32(np.zeros(24 * 24, np.uint32)),
                        mi.Point2f((xs.ravel() + 0.5).astype(np.float32), (ys.ravel() + 0.5).astype(np.float32)))
    t = (depth[..., 0] / np.maximum(opacity[..., 0], 1e-6)).ravel()
    x = mi.Point3f(np.array(o) + np.array(d) * t)
    expected = (np.array(material.albedo(x)).T * opacity.reshape(-1, 1)).reshape(24, 24, 3)
    np.testing.assert_allclose(albedo[shows], expected[shows], atol=2e-4)
    # The normals are unit vectors (premultiplied by the opacity) facing the camera.
    lengths = np.linalg.norm(normal[shows], axis=-1) / opacity[shows][:, 0]
    assert np.allclose(lengths, 1.0, atol=1e-3)
    assert np.all(np.sum(normal.reshape(-1, 3)[shows.ravel()] * np.array(d).T[shows.ravel()], -1) < 0)


def _render_layers(scene, aovs):
    """The film's RGBA and each AOV (by name, (H, W, C)) of one render."""
    image = np.array(mi.render(scene, spp=1), np.float64)
    names = tracing.aov_channels(aovs)
    out, k = {}, 4
    for a in aovs:
        width = sum(1 for n in names if n.split(".")[0] == a)
        out[a], k = image[..., k:k + width], k + width
    return out


def constant_material(albedo, coat=0.0):
    """A ``MaterialField`` of one albedo and coat weight everywhere."""
    m = MaterialField(bound=1.5)
    logit = lambda p: math.log(p / (1 - p)) if p > 0 else -30.0  # noqa: E731
    m.params["albedo1.weight"] = dr.zeros(mi.TensorXf, m.params["albedo1.weight"].shape)
    m.params["albedo1.bias"] = mi.TensorXf(np.array([[logit(a)] for a in (*albedo, coat)], np.float32))
    return m


def test_a_dense_slab_lit_with_learned_materials_is_lambertian_in_their_albedo():
    # The integrator's lit field takes the albedo from the checkpoint's materials, not from
    # the field's colour: a dense slab's face under a directional light of irradiance E at 45
    # degrees shows a E cos / pi (the slab's own colour would give another).
    irradiance, theta = 3.0, math.radians(45.0)
    face, eye = np.array([-0.5, 0.0, 0.0]), np.array([-3.5, 0.5, 0.0])
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "nerf", "transport": "path", "appearance": "lit", "max_depth": 2},
        "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye, face), 8, 8, math.radians(4.0)),
        "sun": {"type": "directional", "direction": [math.cos(theta), -math.sin(theta), 0.0],
                "irradiance": {"type": "rgb", "value": irradiance}}})
    integrator = scene.integrator()
    integrator.field, integrator.grid = Slab(sigma=1e4, a=-0.5, b=0.5, color=(0.9, 0.9, 0.9)), None
    integrator.renderer.materials = constant_material(ALBEDO)
    image = np.array(mi.render(scene, spp=32), np.float64)[..., :3].reshape(-1, 3)
    np.testing.assert_allclose(image, np.broadcast_to(np.array(ALBEDO) * irradiance * math.cos(theta) / math.pi,
                                                      (64, 3)), rtol=3e-3)


def test_a_coated_slab_under_a_constant_sky_shows_its_albedo_and_the_coats_fresnel():
    # Under a constant sky L the slab's face (facing the whole hemisphere) shows
    # (a (1 - k + k (1 - F) / (1 - F_dr)) + k F) L, F the Fresnel reflectance of index 1.5
    # toward the camera, F_dr its cosine-weighted mean over the hemisphere (the coat's
    # transmittance into the paint, over its mean, integrates to 1 under the sky): the coat's
    # mirror, a delta, reaches the sky by sampling alone (weight 1 against next-event estimation).
    sky, k = 0.8, 0.5
    face, eye = np.array([-0.5, 0.0, 0.0]), np.array([-3.5, 2.0, 0.0])
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "nerf", "transport": "path", "appearance": "lit", "max_depth": 2},
        "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye, face), 8, 8, math.radians(2.0)),
        "sky": {"type": "constant", "radiance": {"type": "rgb", "value": sky}}})
    integrator = scene.integrator()
    integrator.field, integrator.grid = Slab(sigma=1e4, a=-0.5, b=0.5, color=(0.9, 0.9, 0.9)), None
    integrator.renderer.materials = constant_material(ALBEDO, coat=k)
    image = np.array(mi.render(scene, spp=256), np.float64)[..., :3].reshape(-1, 3)
    cos = 3.0 / math.hypot(3.0, 2.0)
    fresnel = float(np.array(mi.fresnel(mi.Float(cos), 1.5)[0])[0])
    diffuse = 1 - k + k * (1 - fresnel) / (1 - mi.fresnel_diffuse_reflectance(1.5))
    np.testing.assert_allclose(image.mean(0), (np.array(ALBEDO) * diffuse + k * fresnel) * sky, rtol=0.01)


def test_the_fits_gradients_match_central_differences():
    # d objective / d parameter by Dr.Jit's AD against central differences, for the entry of
    # each kind of parameter the objective depends on most (float32 steps, small across ReLU kinks).
    rng = np.random.default_rng(2)
    n = 256
    take = {"x": mi.Point3f(*(mi.Float(rng.uniform(-0.5, 0.5, n).astype(np.float32)) for _ in range(3))),
            "opacity": mi.Float(rng.uniform(0.6, 1.0, n).astype(np.float32)),
            "shading": mi.Color3f(*(mi.Float(rng.uniform(0.2, 1.5, n).astype(np.float32)) for _ in range(3))),
            "transmitted": mi.Color3f(*(mi.Float(rng.uniform(0.2, 1.4, n).astype(np.float32)) for _ in range(3))),
            "through": mi.Float(rng.uniform(0.6, 0.96, n).astype(np.float32)),
            "coat": mi.Color3f(*(mi.Float(rng.uniform(0.0, 0.2, n).astype(np.float32)) for _ in range(3))),
            "color": mi.Color3f(*(mi.Float(rng.uniform(0.1, 0.9, n).astype(np.float32)) for _ in range(3)))}
    jitter = mi.Vector3f(*(mi.Float(rng.normal(0, 0.03, n).astype(np.float32)) for _ in range(3)))
    background = mi.Color3f(1.0)
    material = MaterialField(bound=1.5, seed=4)
    for name, h in (("albedo1.bias", 1e-2), ("albedo1.weight", 1e-2), ("albedo0.bias", 1e-3), ("grid", 0.05)):
        for v in material.params.values():  # every parameter tracked, as the optimiser tracks them
            dr.enable_grad(v)
        objective, _ = materials.objective_of(material, take, background, jitter)
        dr.backward(objective)
        grad = dr.grad(material.params[name])
        dr.eval(grad)
        grad = grad.numpy().ravel()
        index = int(np.argmax(np.abs(grad)))  # the entry this objective depends on most
        for v in material.params.values():
            dr.disable_grad(v)
        base = material.params[name].numpy().copy()
        sides = []
        for step in (h, -h):
            moved = base.copy()
            moved.ravel()[index] += step
            material.params[name] = mi.TensorXf(moved)
            sides.append(float(materials.objective_of(material, take, background, jitter)[0][0]))
        material.params[name] = mi.TensorXf(base)
        numeric = (sides[0] - sides[1]) / (2 * h)
        assert grad[index] == pytest.approx(numeric, rel=0.02), (name, index, grad[index], numeric)


def test_a_recorded_light_mitsuba_cannot_load_is_named(copy, tmp_path):
    from mi_nerf.train import TrainConfig, train
    (copy / "light.xml").write_text("<scene version='3.0.0'><emitter type='nonesuch'/></scene>")
    with pytest.raises(InputError, match="Mitsuba cannot load .*light.xml"):
        train(copy, tmp_path / "run", TrainConfig(field="hash", materials=True, iters=1), progress=False)
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_the_learned_lights_gradients_match_central_differences():
    """d objective / d log radiance of a texel, through ``envlight.shade`` (samples of random
    texels and transmittances) and the gauge, against central differences."""
    rng = np.random.default_rng(3)
    n, texels = 256, envlight.WIDTH * envlight.HEIGHT
    f32 = lambda a: mi.Float(np.asarray(a, np.float32))  # noqa: E731
    env = dict(field_s=mi.Color3f(*(f32(rng.uniform(0, 0.1, n)) for _ in range(3))),
               field_r=mi.Color3f(*(f32(rng.uniform(0, 0.02, n)) for _ in range(3))),
               field_t=mi.Color3f(*(f32(rng.uniform(0, 0.09, n)) for _ in range(3))),
               vis_s=f32(rng.uniform(0, 2.0 / texels, n * texels)), vis_t=f32(rng.uniform(0, 1.8 / texels, n * texels)),
               bin_r=mi.UInt32(rng.integers(0, texels, n).astype(np.uint32)), coat_r=f32(rng.uniform(0, 0.1, n)),
               texels=texels)
    take = {"x": mi.Point3f(*(f32(rng.uniform(-0.5, 0.5, n)) for _ in range(3))), "opacity": f32(rng.uniform(0.6, 1, n)),
            "through": f32(rng.uniform(0.6, 0.96, n)),
            "color": mi.Color3f(*(f32(rng.uniform(0.1, 0.9, n)) for _ in range(3))),
            "idx": dr.arange(mi.UInt32, n), "env": env}
    jitter = mi.Vector3f(*(f32(rng.normal(0, 0.03, n)) for _ in range(3)))
    material, light = MaterialField(bound=1.5, seed=4), materials.LearnedLight((0.0, 0.0, 1.0), 0.8)
    base = rng.normal(0, 0.3, (texels, 3)).astype(np.float32)
    light.params[light.NAME] = mi.TensorXf(base)
    for v in [*material.params.values(), light.params[light.NAME]]:
        dr.enable_grad(v)
    objective, _ = materials.objective_of(material, take, mi.Color3f(1.0), jitter, light)
    dr.backward(objective)
    grad = dr.grad(light.params[light.NAME]).numpy().ravel()
    for index in np.argsort(-np.abs(grad))[:3]:
        sides = []
        for step in (1e-2, -1e-2):
            moved = base.copy()
            moved.ravel()[index] += step
            light.params[light.NAME] = mi.TensorXf(moved)
            sides.append(float(materials.objective_of(material, take, mi.Color3f(1.0), jitter, light)[0][0]))
        assert grad[index] == pytest.approx((sides[0] - sides[1]) / 2e-2, rel=0.02), index


@pytest.mark.slow  # (a fit of the materials and the light)
def test_a_ball_under_an_unknown_light_finds_the_sun():
    """The ball under a dim sky and a sun, its light not given: the learned map is brightest
    within 25 degrees of the sun (measured: 5, the texel's own size), at the gauge's mean; the
    pixels are reproduced, and the albedo is one colour (after the per-channel scale that an
    unknown light leaves free: within 5% on average over the points the sun lights)."""
    sky_and_sun = {"sky": {"type": "constant", "radiance": {"type": "rgb", "value": 0.3}}, "sun": LIGHTS["sun"]}
    split = _photos_of(sky_and_sun)
    targets = materials.surface_targets(_renderer(), None, split, points=4096)
    material = MaterialField(bound=1.5)
    light = materials.LearnedLight((0.0, 0.0, 1.0), 1.0)
    light.start_from(targets)
    info = materials.fit_albedo(material, targets, 0.0, progress=False, steps=400, light=light)
    e = np.array(light.radiance())
    brightest = envlight.directions((0.0, 0.0, 1.0))[np.argmax(e.sum(0))]
    sun = -np.array(LIGHTS["sun"]["direction"]) / np.linalg.norm(LIGHTS["sun"]["direction"])
    assert np.degrees(np.arccos(np.clip(brightest @ sun, -1, 1))) < 25.0, brightest
    assert (luminance(e) * envlight.solid_angles()).sum() / (4 * np.pi) == pytest.approx(1.0, rel=1e-4)
    assert info["loss"] < 1e-4
    a = np.array(material.evaluate(targets["x"])[0])
    s, _, _ = envlight.shade(light.radiance(), targets["env"], dr.arange(mi.UInt32, dr.width(targets["x"])))
    lit = np.array(s).mean(0) > np.median(np.array(s).mean(0))
    assert np.abs(a[:, lit] / np.median(a[:, lit], axis=1, keepdims=True) - 1).mean() < 0.05
