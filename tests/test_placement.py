"""The field inside a Mitsuba scene: placement (to_world), depth order with the scene's
shapes (a nested ``surfaces`` integrator), HDR radiance through the field, gradients."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import Ball
from conftest import SMALL
from mi_nerf.data import cameras, frame, images
from mi_nerf.render.placement import Placement
from mi_nerf.train import checkpoint
from mi_nerf import fields

W = H = 48
FOV = 0.6  # radians, horizontal


def sensor(eye=(0.0, -4.0, 0.0)):
    return cameras.perspective_sensor_dict(cameras.look_at(eye), W, H, FOV)


def emitter_sphere(centre, radius, radiance):
    """A sphere that only emits: a path tracer sees exactly ``radiance`` on it."""
    return {"type": "sphere", "center": list(centre), "radius": radius,
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": list(radiance)}}}


def wall(y, radiance):
    """An emitting wall at y, facing -y (the cameras), 10 units wide."""
    t = mi.ScalarTransform4f().translate([0.0, y, 0.0]) @ mi.ScalarTransform4f().rotate([1, 0, 0], 90) \
        @ mi.ScalarTransform4f().scale(5.0)
    return {"type": "rectangle", "to_world": t,
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}},
            "emitter": {"type": "area", "radiance": {"type": "rgb", "value": radiance}}}


def render(ball, shapes=None, surfaces=True, env=1.0, eye=(0.0, -4.0, 0.0), spp=1, **integrator):
    """(linear rgb (H, W, 3), field opacity (H, W)) of ``ball`` in a scene."""
    nerf = {"type": "nerf", "aovs": "opacity", **integrator}
    if surfaces:
        nerf["surfaces"] = {"type": "path"}
    scene = {"type": "scene", "integrator": nerf, "sensor": sensor(eye),
             "env": {"type": "constant", "radiance": {"type": "rgb", "value": env}}}
    scene.update(shapes or {})
    scene = mi.load_dict(scene)
    if ball is not None:
        scene.integrator().field, scene.integrator().grid = ball, None
    img = np.array(mi.render(scene, spp=spp))
    return img[..., :3], img[..., -1]


def plain_path(shapes, env=1.0, spp=16):
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "path"}, "sensor": sensor(),
                          "env": {"type": "constant", "radiance": {"type": "rgb", "value": env}}, **shapes})
    return np.array(mi.render(scene, spp=spp))[..., :3]


def test_shape_in_front_hides_the_field():
    """Where a shape lies in front of the field, the pixel is the shape's own rendering."""
    radiance = (0.2, 0.5, 0.9)
    front = {"front": emitter_sphere((0.25, -2.0, 0.1), 0.3, radiance)}
    rgb, opacity = render(Ball(), front)
    alone, alone_opacity = render(Ball(), surfaces=False)
    own = plain_path(front)
    covered = np.all(own == np.float32(radiance), axis=-1)  # pixels the shape covers entirely
    assert (alone_opacity[covered] > 0.99).sum() > 100  # where it hides the opaque ball
    np.testing.assert_allclose(rgb[covered], own[covered], rtol=1e-5)
    assert np.all(opacity[covered] == 0.0)  # the field ends at the shape: nothing of it in front
    # Beside the shape the field shows as it does alone.
    elsewhere = (alone_opacity > 0.999) & np.all(own == 1.0, axis=-1)
    assert elsewhere.sum() > 20
    np.testing.assert_allclose(rgb[elsewhere], alone[elsewhere], atol=1e-5)


@pytest.mark.parametrize("spp", [1, 4])
def test_wall_behind_shows_through_where_the_field_is_thin(spp):
    """Behind the field, the nested radiance L enters as the sRGB background:
    pixel = srgb_to_linear(F + T linear_to_srgb(L)), F the field's own premultiplied colour.
    (With 4 samples per pixel the field is traced once per pixel, the wall once per sample.)"""
    ball = Ball(sigma=3.0)  # optical depth 3.6 through the centre, less towards the rim
    rgb, opacity = render(ball, {"wall": wall(1.5, 0.7)}, env=0.0, spp=spp)
    over_black, opacity_alone = render(ball, surfaces=False, background=mi.ScalarColor3f(0.0))
    np.testing.assert_allclose(opacity, opacity_alone, atol=1e-6)
    f = images.linear_to_srgb(over_black.astype(np.float64))
    expected = images.srgb_to_linear(f + (1.0 - opacity_alone[..., None]) * images.linear_to_srgb(np.float64(0.7)))
    np.testing.assert_allclose(rgb, expected, atol=2e-5)
    clear, solid = opacity < 0.01, opacity > 0.97
    assert clear.sum() > 100 and solid.sum() > 4
    np.testing.assert_allclose(rgb[clear], 0.7, atol=2e-3)
    assert np.all(np.abs(rgb[solid] - 0.7).max(-1) > 0.1)


def test_shapes_without_a_nested_integrator_get_a_path_tracer():
    shapes = {"wall": wall(1.5, 0.7)}
    rgb, opacity = render(Ball(sigma=3.0), shapes, env=0.0)
    rgb_default, opacity_default = render(Ball(sigma=3.0), shapes, surfaces=False, env=0.0)
    np.testing.assert_array_equal(rgb_default, rgb)
    np.testing.assert_array_equal(opacity_default, opacity)


def test_the_default_path_tracer_serves_only_scenes_with_shapes():
    """An integrator that rendered a scene with shapes renders a scene without any as the
    field alone (its alpha the field's opacity), as before."""
    with_shapes = mi.load_dict({"type": "scene", "integrator": {"type": "nerf", "aovs": "opacity"},
                                "sensor": sensor(), "wall": wall(1.5, 0.7)})
    integrator = with_shapes.integrator()
    integrator.field, integrator.grid = Ball(sigma=3.0), None
    mi.render(with_shapes, spp=1)
    alone = mi.load_dict({"type": "scene", "sensor": sensor()})
    img = np.array(mi.render(alone, integrator=integrator, spp=1))
    rgb, opacity = render(Ball(sigma=3.0), surfaces=False)
    np.testing.assert_array_equal(img[..., :3], rgb)
    np.testing.assert_array_equal(img[..., 3], opacity)  # alpha: the field's opacity, not 1


def test_bright_environment_through_an_empty_field_keeps_its_radiance():
    rgb, opacity = render(Ball(sigma=0.0), env=50.0)
    assert np.all(opacity == 0.0)
    np.testing.assert_allclose(rgb, 50.0, rtol=1e-5)


def project(point, eye=(0.0, -4.0, 0.0)):
    """Pixel coordinates (x right, y down) of a world point in ``sensor(eye)``."""
    q = np.linalg.inv(cameras.look_at(eye)) @ np.append(point, 1.0)
    f = W / (2.0 * np.tan(FOV / 2.0))
    return np.array([W / 2 + f * q[0] / -q[2], H / 2 - f * q[1] / -q[2]])


def test_to_world_moves_the_content_to_its_projection():
    where = np.array([0.45, -0.3, 0.25])
    to_world = mi.ScalarTransform4f().translate(where.tolist()) @ mi.ScalarTransform4f().scale(0.5)
    _, opacity = render(Ball(radius=0.3, sigma=20.0), surfaces=False, to_world=to_world)
    ys, xs = np.mgrid[0:H, 0:W] + 0.5
    centroid = np.array([(xs * opacity).sum(), (ys * opacity).sum()]) / opacity.sum()
    assert np.linalg.norm(centroid - project(where)) < 1.0
    assert opacity.max() > 0.95


def test_a_shrunk_field_looks_the_same_only_smaller():
    """Densities scale with to_world: a field at half size seen from half the distance is
    the same image (optical depths are those of the field's own units)."""
    ball = Ball(radius=0.8, sigma=1.5)  # semi-transparent: opacity follows the optical depth
    rgb, opacity = render(ball, surfaces=False, to_world=mi.ScalarTransform4f())
    rgb_half, opacity_half = render(ball, surfaces=False, eye=(0.0, -2.0, 0.0),
                                    to_world=mi.ScalarTransform4f().scale(0.5))
    assert 0.3 < opacity.max() < 0.95
    np.testing.assert_allclose(opacity_half, opacity, atol=1e-4)
    np.testing.assert_allclose(rgb_half, rgb, atol=1e-4)


def test_identity_to_world_and_no_surfaces_render_as_before():
    ball = Ball(radius=0.8, sigma=1.5)
    rgb, opacity = render(ball, surfaces=False)
    rgb_id, opacity_id = render(ball, surfaces=False, to_world=mi.ScalarTransform4f())
    # The same bins either way: the trained ones, continued over the box's chord.
    np.testing.assert_allclose(opacity_id, opacity, atol=1e-5)
    np.testing.assert_allclose(rgb_id, rgb, atol=1e-5)


@pytest.mark.parametrize("distance", [6.0, 12.0])
def test_a_camera_beyond_the_training_range_sees_the_whole_field(distance):
    """near 2, far 6 are the training cameras' range (radius 4), not a clip: from 1.5x and
    3x that distance the camera transport covers what the path transport covers, and the
    ball's closed-form coverage (1 - exp(-sigma chord) at each pixel centre)."""
    ball = Ball(radius=1.2, sigma=30.0)
    eye = (0.0, -distance, 0.0)
    _, camera = render(ball, surfaces=False, eye=eye)
    _, path = render(ball, surfaces=False, eye=eye, transport="path", max_depth=1)
    xs = (np.arange(W) + 0.5) / W * 2 - 1
    ys = ((np.arange(H) + 0.5) / H * 2 - 1)[:, None]
    d = np.stack(np.broadcast_arrays(xs * np.tan(FOV / 2), np.ones((H, W)), -ys * np.tan(FOV / 2)), -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    miss2 = distance ** 2 * (1.0 - d[..., 1] ** 2)  # squared distance of the ray from the centre
    chord = 2.0 * np.sqrt(np.maximum(ball.radius ** 2 - miss2, 0.0))
    exact = 1.0 - np.exp(-ball.sigma * chord)
    assert exact.sum() > 30  # the ball is seen (tens of pixels)
    assert abs(camera.sum() - path.sum()) < 0.01 * path.sum()
    assert abs(camera.sum() - exact.sum()) < 0.01 * exact.sum()


def test_a_crop_box_leaves_out_the_field_outside_it():
    """A crop box (scene coordinates) x >= 0, y >= 0 of a ball seen from -y: each pixel's
    opacity is 1 - exp(-sigma chord) of the ray's chord of the ball past the plane y = 0 on
    the right (d_x > 0), nothing on the left; a crop that holds the field's box changes nothing."""
    ball = Ball(radius=1.2, sigma=30.0)

    def opacity(crop):
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "nerf", "aovs": "opacity"}, "sensor": sensor()})
        scene.integrator().field, scene.integrator().grid = ball, None
        scene.integrator().renderer.crop = crop
        return np.array(mi.render(scene, spp=1))[..., -1]

    xs = (np.arange(W) + 0.5) / W * 2 - 1
    ys = ((np.arange(H) + 0.5) / H * 2 - 1)[:, None]
    d = np.stack(np.broadcast_arrays(xs * np.tan(FOV / 2), np.ones((H, W)), -ys * np.tan(FOV / 2)), -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    half = np.sqrt(np.maximum(ball.radius ** 2 - 16.0 * (1.0 - d[..., 1] ** 2), 0.0))  # eye 4 from the centre
    t0, t1 = 4.0 * d[..., 1] - half, 4.0 * d[..., 1] + half
    chord = np.where(d[..., 0] > 0, np.maximum(t1 - np.maximum(t0, 4.0 / d[..., 1]), 0.0), 0.0) * (half > 0)
    exact = 1.0 - np.exp(-ball.sigma * chord)
    cropped = opacity(((0.0, 0.0, -2.0), (2.0, 2.0, 2.0)))
    assert exact.sum() > 30 and np.all(cropped[:, : W // 2] == 0.0)
    assert abs(cropped.sum() - exact.sum()) < 0.02 * exact.sum() and np.abs(cropped - exact).mean() < 0.01
    np.testing.assert_allclose(opacity(((-2.0,) * 3, (2.0,) * 3)), opacity(None), atol=1e-6)


def test_a_checkpoints_frame_places_the_field_in_its_datas_coordinates(tmp_path):
    """A checkpoint trained in frame F renders, under the scene's to_world T, as the same
    field with the identity frame under T F^-1 (field -> data -> scene), and without a
    to_world as under F^-1 alone: in the coordinates of the data it was trained on."""
    f = fields.ClassicField(**SMALL, seed=3)
    b = f.params["sigma_feature.bias"].numpy().copy()
    b[0, 0] = 1.0  # some density
    f.set_params({"sigma_feature.bias": mi.TensorXf(b)})
    data_frame = frame.Frame(frame.rotation_to_z((0.0, 1.0, 0.2)), np.array([0.3, -0.2, 0.1]), 2.0)
    framed, plain = tmp_path / "framed.npz", tmp_path / "plain.npz"
    checkpoint.save(framed, f, frame=data_frame)
    checkpoint.save(plain, f)
    t = mi.ScalarTransform4f().translate([0.2, 0.1, 0.0]) @ mi.ScalarTransform4f().rotate([0, 0, 1], 30)
    to_world = mi.ScalarTransform4f(np.array(t.matrix) @ data_frame.inverse)
    for placed, expected in (({"to_world": t}, {"to_world": to_world}),
                             ({}, {"to_world": mi.ScalarTransform4f(data_frame.inverse)})):
        rgb, opacity = render(None, surfaces=False, checkpoint=str(framed), samples=32, **placed)
        rgb_ref, opacity_ref = render(None, surfaces=False, checkpoint=str(plain), samples=32, **expected)
        assert 0.05 < opacity.mean() < 0.95
        np.testing.assert_allclose(opacity, opacity_ref, atol=1e-5)
        np.testing.assert_allclose(rgb, rgb_ref, atol=1e-5)


@pytest.mark.parametrize("spp", [1, 2])
def test_gradients_flow_through_a_scene(tmp_path, spp):
    """d(image . weights)/d(parameter) with a wall behind the field: AD through
    render_backward against central differences."""
    f = fields.ClassicField(**SMALL, seed=3)
    b = f.params["sigma_feature.bias"].numpy().copy()
    b[0, 0] = 0.5
    f.set_params({"sigma_feature.bias": mi.TensorXf(b)})
    path = tmp_path / "f.npz"
    checkpoint.save(path, f)
    scene = mi.load_dict({"type": "scene", "sensor": sensor(),
                          "integrator": {"type": "nerf", "checkpoint": str(path), "samples": 32,
                                         "surfaces": {"type": "path"}},
                          "wall": wall(1.0, 0.6)})
    weights = mi.TensorXf(np.random.default_rng(0).uniform(0, 1, (H, W, 4)).astype(np.float32))
    params = mi.traverse(scene.integrator())
    key = "sigma_feature.bias"
    dr.enable_grad(params[key])
    loss = dr.sum(mi.render(scene, params, spp=spp) * weights, axis=None)
    dr.backward(loss)
    grad = params[key].grad.numpy()[0, 0]
    base = params[key].numpy().copy()
    values = []
    for step in (1e-2, -1e-2):
        v = base.copy()
        v[0, 0] += step
        params[key] = mi.TensorXf(v)
        params.update()
        values.append(float(np.sum(np.array(mi.render(scene, spp=spp), np.float64) * weights.numpy())))
    fd = (values[0] - values[1]) / 2e-2
    assert abs(grad) > 1e-2
    assert grad == pytest.approx(fd, rel=0.03)


@pytest.mark.parametrize("props, message", [
    ({"surfaces": {"type": "diffuse"}}, "'surfaces' must be a sampling integrator"),
    ({"to_world": mi.ScalarTransform4f().scale([1.0, 0.0, 1.0])}, "to_world is singular"),
])
def test_bad_scene_parameters_are_named(props, message):
    with pytest.raises(Exception, match=message):  # Mitsuba re-raises a plugin's error as RuntimeError
        mi.load_dict({"type": "nerf", **props})


def test_normals_map_by_the_inverse_transpose():
    """A plane's normal under to_world (rotation, non-uniform scale, shear, translation) against
    float64: the field plane n . x = 0 maps to the world plane of normal M^-T n, which is
    perpendicular to every mapped in-plane vector."""
    m = np.array([[2.0, 0.3, 0.0, 1.0], [0.0, 0.5, 0.2, -2.0], [0.1, 0.0, 1.5, 0.5], [0, 0, 0, 1]])
    place = Placement(m)
    n = np.array([[1.0, 0.0, 0.0], [0.0, 0.6, 0.8], [-0.48, 0.6, 0.64]])
    world = place.normals(mi.Vector3f(n.T.astype(np.float32))).numpy().T
    expected = (np.linalg.inv(m[:3, :3]).T @ n.T).T
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(world, expected, atol=1e-6)
    for normal, mapped in zip(world, n):
        tangents = np.linalg.svd(mapped[None])[2][1:]  # two vectors in the field plane
        np.testing.assert_allclose(normal @ (m[:3, :3] @ tangents.T), 0.0, atol=1e-6)
