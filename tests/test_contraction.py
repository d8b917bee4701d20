"""Scene contraction: the warp against float64, the march's disparity bins, the contracted
march against every bin looked up, the contracted field and grid, and the choice from the data."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.apps import export
from mi_nerf.data import cameras, capture, images
from mi_nerf.errors import InputError
from mi_nerf.fields import HashField, contraction
from mi_nerf.render import march, occupancy, spacing, volume
from mi_nerf.train import checkpoint
from mi_nerf.train.config import TrainConfig
from analytic import random_rays
from conftest import TINY_HASH

R = 1.5
NEAR, FAR, STEPS = 2.0, 6.0, 128


def reference_warp(x, r):
    """float64: x within the inner box, (2 - r/m)(r/m) x beyond it (m = ||x||_inf)."""
    m = np.abs(x).max(0)
    q = r / np.maximum(m, r)
    return x * (2.0 - q) * q


def points(rng, n=2000):
    """Points from the inner box to 1e4 r away, in every direction."""
    return rng.normal(size=(3, n)) * np.exp(rng.uniform(-3.0, 9.0, n))


def test_warp_is_mip_nerf_360s_and_unwarp_inverts_it(rng):
    x = points(rng)
    y = contraction.warp(mi.Point3f(x.astype(np.float32)), R).numpy()
    np.testing.assert_allclose(y, reference_warp(x, R), rtol=2e-6, atol=2e-6)
    m = np.abs(x).max(0)
    inner = m <= R
    assert inner.sum() > 100 and np.array_equal(y[:, inner], x.astype(np.float32)[:, inner])
    # The whole of space in the cube, a point at distance m at warped radius r (2 - r/m).
    np.testing.assert_allclose(np.abs(y).max(0), np.where(inner, m, R * (2.0 - R / np.maximum(m, R))), rtol=2e-6)
    assert np.abs(y).max() < 2.0 * R
    back = contraction.unwarp(mi.Point3f(y), R).numpy()
    near = m < 1e3 * R  # beyond, float32's warped radius no longer tells the distance apart
    np.testing.assert_allclose(back[:, near], x[:, near], rtol=2e-3, atol=1e-6)
    # The cube's face is clipped: a finite point 1e4 r away.
    far = contraction.unwarp(mi.Point3f(2.0 * R, 0.3, -0.2), R).numpy()
    assert np.isfinite(far).all() and 0.9e4 * R < np.abs(far).max() < 1.1e4 * R


def test_spacing_is_even_in_t_inside_the_box_and_in_disparity_beyond(rng):
    o, d = random_rays(rng, 50, radius=1.0)  # cameras inside the inner box, looking anywhere
    NEAR_IN, FAR_IN = 0.1, 4.1  # (the exit lies beyond near)
    grid = occupancy.OccupancyGrid(R, 16, contract=True)
    sp = spacing.Spacing(grid, o, d, NEAR_IN, FAR_IN, STEPS)
    ds = (FAR_IN - NEAR_IN) / STEPS
    t_in, t_out = spacing.box_interval(o, d, R)
    np.testing.assert_allclose(sp.t_lin.numpy(), np.maximum(NEAR_IN, t_out.numpy()), rtol=1e-6)
    np.testing.assert_allclose(sp.r0.numpy(), R, rtol=1e-5)  # the exit is on the box
    first, last = sp.bins(mi.Float(NEAR_IN) + dr.zeros(mi.Float, 50), mi.Float(dr.inf))
    # r^2 / (R0 ds) bins beyond the box: r / ds.
    extra = np.array(last) - np.ceil((sp.t_lin.numpy() - NEAR_IN) / ds)
    np.testing.assert_allclose(extra, R / ds, atol=1.0)
    k = mi.UInt32(np.array(first) + (np.array(last) - np.array(first)) * rng.uniform(0, 1, 50))
    t, delta = sp.sample(k, 0.5)
    s = NEAR_IN + (np.array(k, np.float64) + 0.5) * ds
    t_lin = sp.t_lin.numpy()
    sigma = (s - t_lin) * R / R ** 2
    expected = np.where(s <= t_lin, s, t_lin + R * sigma / (1.0 - sigma))
    np.testing.assert_allclose(t.numpy(), expected, rtol=1e-4)
    np.testing.assert_allclose(sp.s(t).numpy(), s, rtol=1e-5)
    # Beyond the box, 1 / (t - t_lin + R0) falls by ds / r^2 a bin (disparity, evenly).
    kk = mi.UInt32(np.array(last) - 20)
    t0, _ = sp.sample(kk, 0.5)
    t1, d1 = sp.sample(kk + 1, 0.5)
    gap = 1.0 / (t0.numpy() - t_lin + R) - 1.0 / (t1.numpy() - t_lin + R)
    np.testing.assert_allclose(gap, ds / R ** 2, rtol=2e-3)
    lo = NEAR_IN + (np.array(kk, np.float64) + 1.0) * ds  # the bin's interval: its edges' distances
    edges = [t_lin + R * ((e - t_lin) / R) / (1.0 - (e - t_lin) / R) for e in (lo, lo + ds)]
    np.testing.assert_allclose(d1.numpy(), edges[1] - edges[0], rtol=2e-3)


def contracted_grid(rng, g=16):
    cells = np.zeros((g, g, g), bool)
    cells[6:10, 5:11, 4:12] = True            # content in the inner box
    cells[rng.random((g, g, g)) < 0.01] = True  # and scattered, the far shell included
    cells[:, :, 0] = True                      # a wall at the horizon
    cells[:, 13, :] = cells[2, :, :] = True    # and walls 2 to 3 r away (what cameras outside meet)
    grid = occupancy.OccupancyGrid(R, g, contract=True)
    grid.estimate = mi.Float(np.where(cells, 10.0, 0.0).reshape(-1))  # what a checkpoint keeps
    grid.occupied = mi.Bool(cells.reshape(-1))
    return grid


@pytest.mark.parametrize("jitter", [None, 5])
def test_contracted_march_keeps_exactly_the_samples_in_occupied_cells(rng, jitter):
    """Every bin of every ray looked up one by one (no leap): the march keeps those in occupied
    cells, in order, with their intervals; ``advance`` places the same ones."""
    grid = contracted_grid(rng)
    n = 300
    o_in, d_in = random_rays(rng, n // 2, radius=1.2)
    o_out, d_out = random_rays(rng, n - n // 2, radius=8.0)  # meeting the walls beyond near
    o = mi.Point3f(np.concatenate([o_in.numpy(), o_out.numpy()], 1))
    d = mi.Vector3f(np.concatenate([d_in.numpy(), d_out.numpy()], 1))
    seed = None if jitter is None else mi.UInt32(jitter)
    s = march.march(grid, o, d, NEAR, FAR, STEPS, seed)
    first, last = (np.array(a) for a in march.bins(grid, o, d, NEAR, FAR, STEPS))
    sp = spacing.Spacing(grid, o, d, NEAR, FAR, STEPS)
    width = int((last - first).max())
    k = mi.UInt32(np.minimum(first[None] + np.arange(width)[:, None], last[None] - 1).reshape(-1))
    ray = dr.tile(dr.arange(mi.UInt32, n), width)
    u = 0.5 if seed is None else volume.sampler.jitter(seed, ray * sp.stride + k)
    sp_all = spacing.Spacing(grid, dr.gather(mi.Point3f, o, ray), dr.gather(mi.Vector3f, d, ray), NEAR, FAR, STEPS)
    t_all, delta_all = sp_all.sample(k, u)
    x = dr.gather(mi.Point3f, o, ray) + dr.gather(mi.Vector3f, d, ray) * t_all
    real = (np.arange(width)[:, None] < (last - first)[None]).reshape(-1)
    keep = (np.array(grid.lookup(x)) & real).reshape(width, n).T
    t_all, delta_all = t_all.numpy().reshape(width, n).T, delta_all.numpy().reshape(width, n).T
    t, delta, count, offset = np.array(s.t), np.array(s.delta), np.array(s.count), np.array(s.offset)
    np.testing.assert_array_equal(count, keep.sum(1))
    assert s.total > 0 and keep.sum() < 0.8 * real.sum()
    for r in range(n):
        np.testing.assert_array_equal(t[offset[r]:offset[r] + count[r]], t_all[r][keep[r]])
        np.testing.assert_array_equal(delta[offset[r]:offset[r] + count[r]], delta_all[r][keep[r]])
    got = [[] for _ in range(n)]
    kk, end = mi.UInt32(first), mi.UInt32(last)
    for _ in range(400):
        w, kk = march.advance(grid, o, d, dr.arange(mi.UInt32, n), kk, end, NEAR, FAR, STEPS, 8, seed)
        wt, wc = np.array(w.t).reshape(n, 8), np.array(w.count)
        for r in range(n):
            got[r] += list(wt[r, :wc[r]])
        if not np.any(np.array(kk) < last):
            break
    for r in range(n):
        np.testing.assert_array_equal(np.array(got[r], np.float32), t_all[r][keep[r]])


def test_the_contracted_field_is_the_bounded_one_over_the_warped_cube(rng):
    """HashField(contract) at x is the same network over [-2r, 2r]^3 at warp(x): finite out
    to the horizon, and never zero for leaving a box."""
    contracted = HashField(**TINY_HASH, bound=R, contract=True, seed=3)
    plain = HashField(**TINY_HASH, bound=2.0 * R, seed=3)
    x = mi.Point3f(points(rng, 500).astype(np.float32))
    sigma = contracted.density(x).numpy()
    np.testing.assert_allclose(sigma, plain.density(contraction.warp(x, R)).numpy(), rtol=1e-4, atol=1e-6)
    assert np.all(np.isfinite(sigma)) and np.all(sigma > 0)
    assert contracted.config()["contract"] and not plain.config()["contract"]


def test_a_contracted_grid_covers_all_of_space_and_keeps_its_setting(tmp_path, rng):
    grid = occupancy.OccupancyGrid(R, 16, contract=True)
    far = mi.Point3f(points(rng, 500).astype(np.float32))
    _, inside = grid.cell(far)
    assert np.all(np.array(inside))
    # One random point per cell, and its cell is the one it was drawn in.
    index, _ = grid.cell(grid.cell_points(seed=1))
    np.testing.assert_array_equal(np.array(index), np.arange(16 ** 3))
    with pytest.raises(InputError, match="divisible by 16"):
        occupancy.OccupancyGrid(R, 24, contract=True)
    field = HashField(**TINY_HASH, bound=R, contract=True)
    grid = contracted_grid(rng)
    path = tmp_path / "c.npz"
    checkpoint.save(path, field, grid=grid, render=dict(samples=STEPS, near=NEAR, far=FAR, background=[1, 1, 1]))
    loaded, _, loaded_grid = checkpoint.load(path)
    assert loaded.contract and loaded_grid.contract and loaded_grid.extent == 2.0 * R
    o, d = random_rays(rng, 64)
    bg = mi.Color3f(1.0)
    a = volume.render_rays(field, o, d, NEAR, FAR, STEPS, bg, grid=grid)
    b = volume.render_rays(loaded, o, d, NEAR, FAR, STEPS, bg, grid=loaded_grid)
    np.testing.assert_array_equal(np.array(a.rgb), np.array(b.rgb))


def orbit(radius, n=12):
    return np.stack([cameras.look_at([radius * np.cos(a), 0.3, radius * np.sin(a)], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
                     for a in np.linspace(0, 2 * np.pi, n, endpoint=False)])


def test_captures_without_aabb_scale_contract_about_their_cameras():
    poses = orbit(2.0)
    _, _, _, bound, contract = capture.capture_frame({}, poses, np.eye(4), "t.json")
    frame = capture.capture_frame({}, poses, np.eye(4), "t.json")[0]
    eyes = frame.poses_to_field(poses)[:, :3, 3]
    assert contract == pytest.approx(max(1.5, np.abs(eyes).max())) and bound >= contract
    assert capture.capture_frame({"aabb_scale": 4}, poses, np.eye(4), "t.json")[4] == 0.0


class _Split:
    near, far, bound, contract = 2.0, 6.0, 12.0, 4.1


@pytest.mark.parametrize("given, contract, bound", [
    (dict(), 4.1, 4.1),                      # the data's
    (dict(contract=0.0), 0.0, 12.0),         # off: the bounded box
    (dict(bound=3.0), 0.0, 3.0),             # a box given: bounded
    (dict(contract=2.0), 2.0, 2.0),          # its own
    (dict(field="classic"), 0.0, 12.0),      # no grid to contract
])
def test_training_takes_the_datas_contraction_unless_told(given, contract, bound):
    config = TrainConfig(**given)
    config.take_range(_Split())
    assert (config.contract, config.bound) == (contract, bound)
    if contract:
        assert config.new_grid().contract and config.new_field().contract and config.extent == 2.0 * contract


def test_contraction_needs_the_hash_field_and_its_grid():
    with pytest.raises(InputError, match="contract needs the hash field"):
        TrainConfig(field="classic", contract=2.0).check()
    with pytest.raises(InputError, match="contract must be >= 0"):
        TrainConfig(contract=-1.0).check()


def test_exports_crop_a_contracted_field_to_its_box(rng):
    grid = contracted_grid(rng)
    lo, hi = export.occupied_box(grid, export.crop_box(HashField(**TINY_HASH, bound=R, contract=True)))
    assert np.all(lo >= -R) and np.all(hi <= R)   # not the world out to the horizon
    np.testing.assert_allclose(hi - lo, 2 * R)     # the inner box holds content throughout
    lo, hi = export.occupied_box(grid, ([-0.2, -0.2, -0.2], [0.2, 0.4, 0.2]))
    np.testing.assert_allclose(lo, [-0.2, -0.2, -0.2]) and np.testing.assert_allclose(hi, [0.2, 0.4, 0.2])
    with pytest.raises(InputError, match="crop must be six numbers"):
        export.crop_box(None, [1, 0, 0, 0, 1, 1])
    # The object's box where the data has one (a capture's mesh is its object, not its room).
    room = HashField(**TINY_HASH, bound=6.0)
    np.testing.assert_array_equal(export.crop_box(room, box=1.5)[1], [1.5, 1.5, 1.5])
    np.testing.assert_array_equal(export.crop_box(room)[1], [6.0, 6.0, 6.0])


def test_the_nerf_integrator_renders_a_contracted_field(tmp_path, rng):
    """A contracted checkpoint in ``<integrator type="nerf">``: the image of its own rays
    marched through the contracted grid, depths beyond the box included."""
    from test_integrator import ANGLE, C2W, H, W, scene_xml
    field, grid = HashField(**TINY_HASH, bound=R, contract=True, seed=2), contracted_grid(rng)
    path = tmp_path / "c.npz"
    checkpoint.save(path, field, grid=grid, render=dict(samples=STEPS, near=NEAR, far=FAR, background=[1, 1, 1]))
    img = np.array(mi.render(mi.load_string(scene_xml(
        f'<integrator type="nerf"><string name="checkpoint" value="{path}"/>'
        '<string name="aovs" value="depth"/></integrator>'))))
    ys, xs = np.mgrid[0:H, 0:W]
    o, d = cameras.rays(cameras.flatten_poses([C2W]), cameras.flatten_intrinsics(cameras.pinhole(W, H, ANGLE)),
                        mi.UInt32(np.zeros(W * H, np.uint32)),
                        mi.Point2f(mi.Float(xs.ravel() + 0.5), mi.Float(ys.ravel() + 0.5)))
    ref = volume.render_rays(field, o, d, NEAR, FAR, STEPS, mi.Color3f(1.0), grid=grid)
    rgb = images.srgb_to_linear(np.clip(np.array(ref.rgb).T.reshape(H, W, 3), 0, 1))
    np.testing.assert_allclose(img[..., :3], rgb, atol=2e-4)
    np.testing.assert_allclose(img[..., 3], np.array(ref.depth).reshape(H, W), rtol=1e-4)


def test_a_contracted_grids_estimates_are_densities_per_warped_unit():
    """sigma m^2 / r^2 beyond the box (the world length of a warped one), so that a small
    density that is opaque over the far cells' long bins is not culled; the threshold's cap
    is the inner box's mean."""
    grid = occupancy.OccupancyGrid(R, 16, contract=True)
    grid.update(lambda x: dr.full(mi.Float, 0.02, dr.width(x)), seed=3)
    m = np.abs(grid.cell_points(seed=3).numpy()).max(0)
    expected = 0.02 * np.maximum(m / R, 1.0) ** 2
    np.testing.assert_allclose(np.array(grid.estimate), expected, rtol=1e-4)
    # The inner mean 0.02 is below 5% of the threshold: the cap is 0.05.
    np.testing.assert_array_equal(np.array(grid.occupied), expected > 0.05)
    assert 0.3 < np.mean(expected > 0.05) < 0.95


def test_the_nerf_integrator_sees_a_contracted_field_whole_in_its_frame(tmp_path, rng):
    """Through a checkpoint's frame (a capture's), camera rays march from the camera centre
    to infinity as in training (not only through the box); depths in scene units."""
    from test_integrator import ANGLE, C2W, H, W, scene_xml
    from mi_nerf.data.frame import Frame, rotation_to_z
    frame = Frame(rotation_to_z((0.0, 1.0, 0.0)), np.array([0.3, -0.2, 0.1]), 2.0)
    field, grid = HashField(**TINY_HASH, bound=R, contract=True, seed=4), contracted_grid(rng)
    path = tmp_path / "c.npz"
    checkpoint.save(path, field, grid=grid, frame=frame,
                    render=dict(samples=STEPS, near=NEAR, far=FAR, background=[1, 1, 1]))
    scene = mi.load_string(scene_xml(f'<integrator type="nerf"><string name="checkpoint" value="{path}"/>'
                                     '<string name="aovs" value="depth"/></integrator>'))
    assert scene.integrator().renderer.whole
    img = np.array(mi.render(scene))
    ys, xs = np.mgrid[0:H, 0:W]
    o, d = cameras.rays(cameras.flatten_poses(frame.poses_to_field([C2W])),
                        cameras.flatten_intrinsics(cameras.pinhole(W, H, ANGLE)), mi.UInt32(np.zeros(W * H, np.uint32)),
                        mi.Point2f(mi.Float(xs.ravel() + 0.5), mi.Float(ys.ravel() + 0.5)))
    ref = volume.render_rays(field, o, d, NEAR, FAR, STEPS, mi.Color3f(1.0), grid=grid)
    rgb = images.srgb_to_linear(np.clip(np.array(ref.rgb).T.reshape(H, W, 3), 0, 1))
    np.testing.assert_allclose(img[..., :3], rgb, atol=5e-4)
    np.testing.assert_allclose(img[..., 3], np.array(ref.depth).reshape(H, W) / frame.scale, rtol=2e-3)
    # Placed in a scene, it is its box.
    placed = mi.load_string(scene_xml(f'<integrator type="nerf"><string name="checkpoint" value="{path}"/>'
                                      '<transform name="to_world"><scale value="1"/></transform></integrator>'))
    assert not placed.integrator().renderer.whole


@pytest.mark.slow
def test_a_capture_without_aabb_scale_trains_contracted(tmp_path):
    """From the data to the checkpoint: the capture's contraction is the run's, recorded in
    its settings, its field and its grid."""
    import json
    import captures
    from mi_nerf import data
    from mi_nerf.train import rundir
    from mi_nerf.train.loop import train
    from conftest import TINY_TRAINING
    folder = tmp_path / "capture"
    captures.render(folder, frames=6)
    captures.write_ngp(folder, frames=6)
    meta = json.loads((folder / "transforms.json").read_text())
    for key in ("aabb_scale", "scale", "offset"):
        meta.pop(key)
    (folder / "transforms.json").write_text(json.dumps(meta))
    split = data.load_split(folder, "train")
    assert split.contract > 1.5
    train(folder, tmp_path / "run", TrainConfig(**TINY_TRAINING, iters=3), progress=False)
    field, meta, grid = checkpoint.load(rundir.checkpoint_path(tmp_path / "run"))
    assert field.contract and grid.contract and field.bound == grid.bound == pytest.approx(split.contract)
    assert split.object_box is None and meta["render"]["box"] is None  # no object box without scale/offset
    assert json.loads(rundir.config_path(tmp_path / "run").read_text())["contract"] == pytest.approx(split.contract)
