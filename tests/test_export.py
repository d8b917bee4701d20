"""mi-nerf export: the field as a PLY mesh and as a gridvolume, checked against closed
forms (a ball) and against a trained field's own opacity (silhouette IoU)."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import TINY_TRAINING
from mi_nerf.data import cameras, groundtruth, images
from mi_nerf.apps import cli, evaluate, export
from mi_nerf import data, train
from analytic import Ball

RES = 64  # silhouette images


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


# ---------------------------------------------------------------------- closed forms
def test_ball_mesh_lies_on_the_level_set():
    """Marching cubes of a ball of density falling linearly from 100 at the centre to 0 at
    radius 1: the surface sigma = 25 is the sphere of radius 0.75."""
    class Cone(Ball):
        def density(self, x):
            return 100.0 * dr.maximum(1.0 - dr.norm(mi.Vector3f(x)), 0.0)
    verts, faces, colour = export.mesh(Cone(rgb=(0.8, 0.4, 0.2)), None, 48, 25.0)
    r = np.linalg.norm(verts, axis=1)
    np.testing.assert_allclose(r, 0.75, atol=3.0 / 47 * 0.05)  # linear data: exact up to rounding
    a, b, c = (verts[faces[:, k]] for k in range(3))
    outward = np.einsum("ij,ij->i", np.cross(b - a, c - a), a + b + c)
    assert np.all(outward > 0)  # counter-clockwise seen from outside
    np.testing.assert_allclose(colour, np.broadcast_to(images.srgb_to_linear(np.array([0.8, 0.4, 0.2])), colour.shape),
                               atol=1e-6)


def test_a_mesh_of_a_field_with_materials_is_coloured_by_its_albedo(tmp_path):
    """With learned materials the vertex colours are the albedo there (not the photographed
    colour, whose light is baked in)."""
    from mi_nerf.fields.material import MaterialField
    material = MaterialField(bound=1.5, seed=3)
    ball = Ball(radius=0.5, rgb=(0.1, 0.6, 0.9))
    verts, _, colour = export.mesh(ball, None, 24, 25.0, materials=material)
    expected = np.array(material.albedo(mi.Point3f(*(mi.Float(np.ascontiguousarray(verts[:, k])) for k in range(3)))))
    np.testing.assert_allclose(colour, expected.T, atol=1e-6)
    assert np.abs(colour - images.srgb_to_linear(np.array([0.1, 0.6, 0.9]))).max() > 0.05


def test_ply_loads_in_mitsuba_with_its_vertex_colours(tmp_path):
    verts, faces, colour = export.mesh(Ball(radius=0.5, rgb=(0.1, 0.6, 0.9)), None, 24, 25.0)
    colour = colour * np.linspace(0.5, 1.0, len(colour))[:, None]  # distinct per vertex
    export.write_ply(tmp_path / "b.ply", verts, faces, colour)
    mesh = mi.load_dict({"type": "ply", "filename": str(tmp_path / "b.ply")})
    assert mesh.vertex_count() == len(verts) and mesh.face_count() == len(faces)
    params = mi.traverse(mesh)
    np.testing.assert_array_equal(np.array(params["vertex_positions"]).reshape(-1, 3), verts)
    np.testing.assert_array_equal(np.array(params["faces"]).reshape(-1, 3), faces)
    np.testing.assert_allclose(np.array(params["vertex_color"]).reshape(-1, 3), colour, rtol=1e-6)


def test_volume_is_the_density_where_the_scene_puts_it(tmp_path):
    """The exported grid, read by Mitsuba's gridvolume through the XML's to_world, gives the
    field's density at scene points (a ball of density 10, radius 0.5, off centre)."""
    ball = Ball(centre=(0.3, -0.2, 0.1), radius=0.5, sigma=10.0)
    sigma, albedo, lattice = export.density_volume(ball, None, 40)
    assert sigma.shape == lattice.shape[::-1] and albedo.shape == sigma.shape + (3,)
    export.write_vol(tmp_path / "b.vol", sigma)
    lo = lattice.lo - 0.5 * lattice.h
    size = np.array(lattice.shape) * lattice.h
    to_world = mi.ScalarTransform4f().translate(lo.tolist()) @ mi.ScalarTransform4f().scale(size.tolist())
    vol = mi.load_dict({"type": "gridvolume", "filename": str(tmp_path / "b.vol"), "to_world": to_world,
                        "filter_type": "nearest"})
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.4, 1.4, (4000, 3)).astype(np.float32)
    # Nearest lookups: compare with the ball's density at the nearest lattice point.
    snapped = lattice.lo + lattice.h * np.round((pts - lattice.lo) / lattice.h)
    it = dr.zeros(mi.Interaction3f, len(pts))
    it.p = mi.Point3f(*(mi.Float(pts[:, k]) for k in range(3)))
    got = np.array(vol.eval_1(it))
    inside = np.linalg.norm(snapped - np.array(ball.centre), axis=1) < 0.5
    far = np.abs(np.linalg.norm(snapped - np.array(ball.centre), axis=1) - 0.5) > 1e-4  # not on the rim
    np.testing.assert_allclose(got[far], np.where(inside, 10.0, 0.0)[far], atol=1e-6)
    np.testing.assert_allclose(albedo[sigma > 0], np.broadcast_to(images.srgb_to_linear(np.array(ball.rgb)),
                                                                   albedo[sigma > 0].shape), atol=1e-6)


# ---------------------------------------------------------------------- a trained field
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A hash field trained on a small scene (a sphere and a box on nothing), with its grid,
    away from the origin at twice the field's scale: its dataset is framed (``frame``), and
    the exports must come back in the scene's coordinates to match the views of the data."""
    root = tmp_path_factory.mktemp("export")
    xml = root / "two.xml"
    xml.write_text(
        '<scene version="3.0.0"><integrator type="path"><boolean name="hide_emitters" value="true"/></integrator>'
        '<emitter type="constant"><rgb name="radiance" value="1"/></emitter>'
        '<shape type="sphere"><point name="center" x="5.8" y="0.4" z="2.2"/><float name="radius" value="1.1"/>'
        '<bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.2, 0.1"/></bsdf></shape>'
        '<shape type="cube"><transform name="to_world"><scale value="0.7, 1.0, 0.6"/>'
        '<translate x="3.8" y="-0.6" z="1.6"/></transform>'
        '<bsdf type="diffuse"><rgb name="reflectance" value="0.1, 0.3, 0.8"/></bsdf></shape></scene>')
    spec = groundtruth.DatasetSpec(scene=str(xml), res=32, train=16, val=0, test=2, spp=4)
    groundtruth.render_dataset(str(xml), root / "data", spec, progress=False)
    cfg = train.TrainConfig(**TINY_TRAINING, samples=32, iters=300)
    train.train(root / "data", root / "run", cfg, progress=False)
    assert not data.load_split(root / "data", "test").frame.is_identity
    return root


def field_silhouette(root, pose, angle):
    scene = evaluate.nerf_scene(root / "run" / "checkpoint.npz", pose, RES, RES, angle, aovs="opacity")
    return np.array(mi.render(scene))[..., -1] > 0.5


@pytest.mark.slow
def test_exported_mesh_matches_the_fields_silhouette(trained):
    out = trained / "field.ply"
    assert cli.main(["export", str(trained / "run"), str(out), "--res", "96"]) == 0
    truth = data.load_split(trained / "data", "test")
    for view in range(2):
        sensor = cameras.perspective_sensor_dict(truth.poses[view], RES, RES, truth.camera_angle_x)
        scene = mi.load_dict({"type": "scene", "integrator": {"type": "depth"}, "sensor": sensor,
                              "mesh": {"type": "ply", "filename": str(out)}})
        mesh = np.array(mi.render(scene, spp=4))[..., 0] > 0
        assert iou(mesh, field_silhouette(trained, truth.poses[view], truth.camera_angle_x)) >= 0.9
    # The scene written beside it renders the mesh under light.
    img = np.array(mi.render(mi.load_file(str(out) + ".xml", spp="2", res="64")))
    assert np.all(np.isfinite(img)) and img.mean() > 0.05


@pytest.mark.slow
def test_exported_volume_matches_the_fields_silhouette(trained):
    out = trained / "field.vol"
    assert cli.main(["export", str(trained / "run"), str(out), "--res", "48"]) == 0
    assert (trained / "field_albedo.vol").exists()
    truth = data.load_split(trained / "data", "test")
    for view in range(2):
        # The written scene's medium, alone, absorbing only, in front of a white sky: pixel = T.
        scene = mi.load_file(str(out) + ".xml", spp="32")
        medium = [m for m in scene.shapes() if m.interior_medium() is not None][0].interior_medium()
        params = mi.traverse(medium)
        params["albedo.data"] = dr.zeros(mi.TensorXf, params["albedo.data"].shape)
        params.update()
        sensor = mi.load_dict(cameras.perspective_sensor_dict(truth.poses[view], RES, RES, truth.camera_angle_x))
        alone = mi.load_dict({"type": "scene", "integrator": {"type": "volpath", "max_depth": 64},
                              "sky": {"type": "constant", "radiance": {"type": "rgb", "value": 1.0}},
                              "cube": [s for s in scene.shapes() if s.interior_medium() is not None][0]})
        transmittance = np.array(mi.render(alone, sensor=sensor, spp=32))[..., 0]
        assert iou(transmittance < 0.5, field_silhouette(trained, truth.poses[view], truth.camera_angle_x)) >= 0.85
    img = np.array(mi.render(mi.load_file(str(out) + ".xml", spp="2", res="64")))
    assert np.all(np.isfinite(img)) and img.mean() > 0.05


@pytest.mark.slow
def test_export_errors_name_their_input(trained, tmp_path, capsys):
    def error(argv):
        assert cli.main(argv) == 2
        return capsys.readouterr().err
    assert "checkpoint.npz" in error(["export", str(tmp_path), str(tmp_path / "a.ply")])
    assert "a.obj" in error(["export", str(trained / "run"), str(tmp_path / "a.obj")])
    assert "threshold 1e+09 leaves nothing" in error(["export", str(trained / "run"), str(tmp_path / "a.ply"),
                                                      "--threshold", "1e9", "--res", "16"])
    assert not list(tmp_path.iterdir())  # nothing half-written
