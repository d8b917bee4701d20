"""The nerf integrator inside Mitsuba: XML, rendering, AOVs, gradients, errors."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import SMALL
from mi_nerf.data import cameras, images
from mi_nerf.train import checkpoint
from mi_nerf import fields
from mi_nerf.render import volume

W, H, ANGLE = 12, 8, 0.7
C2W = cameras.look_at((3.0, -2.0, 1.2))


def scene_xml(integrator: str, emitter: str = "") -> str:
    m = cameras.mitsuba_to_world(C2W).matrix.numpy().reshape(4, 4)
    matrix = " ".join(f"{v:.9g}" for v in m.ravel())
    return f"""<scene version="3.0.0">
  {integrator}
  {emitter}
  <sensor type="perspective"><float name="fov" value="{np.degrees(ANGLE)}"/><string name="fov_axis" value="x"/>
    <transform name="to_world"><matrix value="{matrix}"/></transform>
    <film type="hdrfilm"><integer name="width" value="{W}"/><integer name="height" value="{H}"/>
      <rfilter type="box"/></film></sensor>
</scene>"""


@pytest.fixture(scope="module")
def small_checkpoint(tmp_path_factory):
    f = fields.ClassicField(**SMALL, seed=5)
    b = f.params["sigma_feature.bias"].numpy().copy()  # .numpy() may view Dr.Jit memory
    b[0, 0] = 0.2  # some density, so that the image is not just background
    f.set_params({"sigma_feature.bias": mi.TensorXf(b)})
    path = tmp_path_factory.mktemp("ckpt") / "small.npz"
    checkpoint.save(path, f)
    return path, f


class InBox:
    """``field`` confined to its box: no density outside [-bound, bound]^3."""

    def __init__(self, field):
        self.field = field

    def __getattr__(self, name):
        return getattr(self.field, name)

    def __call__(self, x, d):
        sigma, rgb = self.field(x, d)
        inside = dr.all(dr.abs(mi.Vector3f(x)) <= self.field.bound)
        return dr.select(inside, sigma, 0.0), rgb


def direct_render(f, samples=24, near=2.0, far=6.0):
    """The same image computed without Mitsuba: our rays through pixel centres, the field
    wherever they cross its box, at the bins of [near, far] continued both ways (from 0,
    as near is a whole number of steps; the camera is 3.8 from the centre, the box's far
    corner at most 6.4)."""
    ys, xs = np.mgrid[0:H, 0:W]
    o, d = cameras.rays(cameras.flatten_poses([C2W]), cameras.flatten_intrinsics(cameras.pinhole(W, H, ANGLE)),
                        mi.UInt32(np.zeros(W * H, np.uint32)),
                        mi.Point2f(mi.Float(xs.ravel() + 0.5), mi.Float(ys.ravel() + 0.5)))
    dt = (far - near) / samples
    assert abs(near / dt - round(near / dt)) < 1e-9
    return volume.render_rays(InBox(f), o, d, 0.0, 8.0, round(8.0 / dt), mi.Color3f(1.0))


def test_xml_scene_renders_the_field(small_checkpoint):
    path, f = small_checkpoint
    scene = mi.load_string(scene_xml(
        f'<integrator type="nerf"><string name="checkpoint" value="{path}"/>'
        '<integer name="samples" value="24"/><string name="aovs" value="depth,opacity"/></integrator>'))
    img = np.array(mi.render(scene))
    assert img.shape == (H, W, 5)
    ref = direct_render(f)
    rgb = images.srgb_to_linear(np.clip(np.array(ref.rgb).T.reshape(H, W, 3), 0, 1))
    np.testing.assert_allclose(img[..., :3], rgb, atol=2e-4)
    np.testing.assert_allclose(img[..., 3], np.array(ref.depth).reshape(H, W), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(img[..., 4], np.array(ref.opacity).reshape(H, W), atol=1e-5)
    assert 0.05 < img[..., 4].mean() < 0.999


ENV_INTEGRATOR = ('<integrator type="nerf"><integer name="samples" value="8"/><integer name="seed" value="2"/>'
                  '<string name="background" value="environment"/></integrator>')


@pytest.mark.parametrize("radiance", [(0.25, 0.5, 0.75), (50.0, 2.0, 0.5)])
def test_fresh_field_and_environment_background(radiance):
    scene = mi.load_string(scene_xml(ENV_INTEGRATOR, '<emitter type="constant"><rgb name="radiance" '
                                                     f'value="{", ".join(map(str, radiance))}"/></emitter>'))
    f = scene.integrator().field
    assert f.kind == "classic" and f.config()["seed"] == 2
    # An empty field shows the background alone: the environment's radiance, exactly,
    # and an HDR one (50) too, although the field composites in sRGB.
    params = mi.traverse(scene.integrator())
    b = params["sigma_feature.bias"].numpy().copy()
    b[0, 0] = -1e4
    params["sigma_feature.bias"] = mi.TensorXf(b)
    params.update()
    img = np.array(mi.render(scene))
    np.testing.assert_allclose(img[..., :3], np.broadcast_to(radiance, (H, W, 3)), rtol=1e-4)


def test_environment_background_needs_an_environment():
    with pytest.raises(Exception) as err:
        mi.render(mi.load_string(scene_xml(ENV_INTEGRATOR)))
    assert "no environment emitter" in str(err.value.__cause__ or err.value)


def test_checkpoint_says_how_to_render_it(tmp_path):
    """An XML naming only the checkpoint renders with the settings it was trained with."""
    f = fields.ClassicField(**SMALL)
    path = tmp_path / "c.npz"
    checkpoint.save(path, f, render=dict(samples=24, near=2.5, far=5.0, background=[0.0, 0.5, 1.0]))
    scene = mi.load_string(scene_xml(f'<integrator type="nerf"><string name="checkpoint" value="{path}"/></integrator>'))
    integ = scene.integrator()
    assert (integ.samples, integ.near, integ.far) == (24, 2.5, 5.0)
    np.testing.assert_array_equal(np.array(integ.background), [0.0, 0.5, 1.0])
    scene = mi.load_string(scene_xml(f'<integrator type="nerf"><string name="checkpoint" value="{path}"/>'
                                     '<integer name="samples" value="7"/></integrator>'))
    assert scene.integrator().samples == 7  # the XML still decides where it speaks


@pytest.mark.parametrize("props, message", [
    ('<float name="nearr" value="1"/>', "unknown parameter.*nearr"),
    ('<float name="near" value="6"/><float name="far" value="2"/>', "near < far"),
    ('<integer name="samples" value="0"/>', "samples must be at least 1"),
    ('<string name="checkpoint" value="/nonexistent/x.npz"/>', "checkpoint /nonexistent/x.npz does not exist"),
    ('<string name="field" value="mystery"/>', "field must be one of"),
    ('<string name="encoding" value="fourier"/>', "encoding must be"),
    ('<string name="aovs" value="shininess"/>', "unknown aovs shininess"),
    ('<string name="background" value="sky"/>', "background must be"),
    ('<string name="crop" value="0 0 0 1 1"/>', "crop must be 'x0 y0 z0 x1 y1 z1'"),
    ('<string name="crop" value="0 0 0 1 -1 1"/>', "crop must be 'x0 y0 z0 x1 y1 z1'"),
])
def test_bad_parameters_are_named(props, message):
    with pytest.raises(Exception, match=message):
        mi.load_string(scene_xml(f'<integrator type="nerf">{props}</integrator>'))


def test_checkpoint_of_another_encoding(small_checkpoint):
    path, _ = small_checkpoint
    with pytest.raises(Exception, match="trained with encoding 'frequency', not 'none'"):
        mi.load_string(scene_xml(f'<integrator type="nerf"><string name="checkpoint" value="{path}"/>'
                                 '<string name="encoding" value="none"/></integrator>'))


def test_mitsuba_gradients_match_direct_autodiff(small_checkpoint):
    path, f = small_checkpoint
    scene = mi.load_string(scene_xml(
        f'<integrator type="nerf"><string name="checkpoint" value="{path}"/><integer name="samples" value="24"/>'
        '<integer name="chunk" value="500"/></integrator>'))  # several chunks per image
    params = mi.traverse(scene.integrator())
    keys = ["layer1.weight", "sigma_feature.bias", "rgb.weight"]
    for k in keys:
        dr.enable_grad(params[k])
    target = mi.TensorXf(np.full((H, W, 3), 0.3, np.float32))
    img = mi.render(scene, params)
    dr.backward(dr.mean(dr.square(img - target), axis=None))
    ours = {k: params[k].grad.numpy() for k in keys}

    g = fields.ClassicField(**f.config())
    g.set_params({k: mi.TensorXf(v.numpy()) for k, v in f.params.items()})
    for k in keys:
        dr.enable_grad(g.params[k])
    out = direct_render(g)
    lin = mi.TensorXf(dr.ravel(mi.Color3f(*(dr.select(c <= 0.04045, c / 12.92, dr.power((c + 0.055) / 1.055, 2.4))
                                          for c in (dr.clip(out.rgb[i], 0, 1) for i in range(3))))), (H * W, 3))
    dr.backward(dr.mean(dr.square(lin - 0.3), axis=None))
    for k in keys:
        np.testing.assert_allclose(ours[k], g.params[k].grad.numpy(), rtol=1e-3, atol=1e-7)


@pytest.mark.slow
def test_standard_optimisation_loop_lowers_the_loss(small_checkpoint):
    """The README's loop: render, loss, dr.backward, optimiser step, params.update."""
    path, _ = small_checkpoint
    scene = mi.load_string(scene_xml(
        f'<integrator type="nerf"><string name="checkpoint" value="{path}"/><integer name="samples" value="16"/>'
        '<boolean name="jitter" value="true"/></integrator>'))
    target = mi.TensorXf(np.tile(np.linspace(0.1, 0.9, W, dtype=np.float32)[None, :, None], (H, 1, 3)))
    params = mi.traverse(scene.integrator())
    opt = mi.ad.Adam(lr=3e-3)
    for k in params.keys():
        opt[k] = params[k]
    params.update(opt)
    losses = []
    for it in range(30):
        img = mi.render(scene, params, seed=it)
        loss = dr.mean(dr.square(img - target), axis=None)
        dr.backward(loss)
        opt.step()
        params.update(opt)
        losses.append(float(loss.numpy()))
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:5])


def test_a_crop_box_empties_the_field_outside_it():
    """A dense ball of radius 0.6 seen from -y: cropped to x >= 0.2, a pixel's opacity is 1
    exactly where its ray meets the ball at some x >= 0.2, the closed form of its chord."""
    from analytic import Ball
    c2w = cameras.look_at((0.0, -4.0, 0.0))
    res = 24
    scene = mi.load_dict({"type": "scene", "integrator": {"type": "nerf", "samples": 256, "aovs": "opacity",
                                                          "crop": "0.2 -2 -2 2 2 2"},
                          "sensor": cameras.perspective_sensor_dict(c2w, res, res, 0.5)})
    integrator = scene.integrator()
    integrator.field, integrator.grid = Ball(radius=0.6, sigma=1e3), None
    opacity = np.array(mi.render(scene, spp=1))[..., -1]
    ys, xs = np.mgrid[0:res, 0:res]
    o, d = cameras.rays(cameras.flatten_poses([c2w]), cameras.flatten_intrinsics(cameras.pinhole(res, res, 0.5)),
                        mi.UInt32(np.zeros(res * res, np.uint32)),
                        mi.Point2f(mi.Float(xs.ravel() + 0.5), mi.Float(ys.ravel() + 0.5)))
    o, d = np.array(o).T.astype(np.float64), np.array(d).T.astype(np.float64)
    b, c = (o * d).sum(1), (o * o).sum(1) - 0.36   # |o + t d|^2 = 0.36
    disc = b * b - c
    t0, t1 = -b - np.sqrt(np.maximum(disc, 0)), -b + np.sqrt(np.maximum(disc, 0))
    x_max = np.maximum(o[:, 0] + t0 * d[:, 0], o[:, 0] + t1 * d[:, 0])
    inside = (disc > 0) & (x_max > 0.25)
    outside = (disc <= 0) | (x_max < 0.15)
    assert inside.sum() > 20 and outside.sum() > 200
    flat = opacity.ravel()
    assert flat[inside].min() > 0.99 and flat[outside].max() < 1e-6
