"""The occupancy grid: what it culls, and that culling does not change the image."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from analytic import BOUND, CELL, G, CellField, random_rays
from conftest import TINY_HASH
from mi_nerf.train import checkpoint
from mi_nerf import fields
from mi_nerf.render import occupancy, volume



def test_never_culls_a_cell_above_threshold(rng):
    per_cell = rng.exponential(1.0, G ** 3) * (rng.random(G ** 3) < 0.2)
    f = CellField(per_cell)
    grid = occupancy.OccupancyGrid(BOUND, G, threshold=0.5, decay=0.95)
    grid.update(f.density, seed=1)
    # The threshold never exceeds the mean estimate (so a young field is not culled away).
    threshold = min(0.5, per_cell.astype(np.float32).mean())
    assert threshold < 0.5
    np.testing.assert_array_equal(np.array(grid.occupied), per_cell.astype(np.float32) > threshold)
    assert grid.occupied_fraction() == pytest.approx(np.mean(per_cell.astype(np.float32) > threshold))
    # Every cell whose density is above the threshold stays occupied.
    assert np.all(np.array(grid.occupied)[per_cell > 0.5])
    # Decay lowers estimates of cells that emptied, but never below what is measured now.
    f2 = CellField(per_cell * 0.0)
    grid.update(f2.density, seed=2)
    np.testing.assert_allclose(np.array(grid.estimate), 0.95 * per_cell, rtol=1e-6)


def test_grid_sampling_matches_dense_sampling(rng):
    per_cell = np.zeros((G, G, G))
    per_cell[5:11, 6:10, 4:12] = 3.0     # a box of 6 x 4 x 8 cells (indexed z, y, x)
    per_cell[7, 7, 7] = 40.0             # and a dense core
    f = CellField(per_cell.ravel())
    grid = occupancy.OccupancyGrid(BOUND, G, threshold=0.01)
    grid.update(f.density)
    o, d = random_rays(rng)
    bg = mi.Color3f(0.9, 0.8, 1.0)
    dense = volume.render_rays(f, o, d, 2.0, 6.0, 256, bg)
    assert 0.1 < np.array(dense.opacity).mean() < 0.9
    for strategy in ("pre-pass", "waves"):  # training's, rendering's
        culled = volume.render_rays(f, o, d, 2.0, 6.0, 256, bg, grid=grid, strategy=strategy)
        # Culled samples had zero density; terminated tails carry transmittance below 1e-4.
        np.testing.assert_allclose(np.array(culled.rgb), np.array(dense.rgb), atol=2e-4)
        np.testing.assert_allclose(np.array(culled.opacity), np.array(dense.opacity), atol=2e-4)
        # Samples exist only in the 192 occupied cells of 4096 (which these rays aim at).
        assert culled.evaluated <= culled.generated < 0.2 * dense.generated


def test_empty_field_is_background_and_evaluates_nothing(rng):
    f = CellField(np.zeros(G ** 3))
    grid = occupancy.OccupancyGrid(BOUND, G, threshold=0.01)
    grid.update(f.density)
    assert grid.occupied_fraction() == 0.0
    o, d = random_rays(rng, 100)
    # The waves over the whole march (a field without deferred shading), and the streamed
    # rendering of a deferred hash field through the same empty grid.
    for fld in (f, fields.HashField(**TINY_HASH)):
        out = volume.render_rays(fld, o, d, 2.0, 6.0, 64, mi.Color3f(0.25, 0.5, 0.75), grid=grid)
        assert out.evaluated == out.generated == out.colored == 0
        np.testing.assert_array_equal(np.array(out.rgb).T, np.broadcast_to([0.25, 0.5, 0.75], (100, 3)))


def test_rays_outside_the_box_evaluate_nothing():
    grid = occupancy.OccupancyGrid(BOUND, G)  # fresh: every cell counts as occupied
    o = mi.Point3f(np.array([[0, 0, 5], [5, 5, 0], [-4, 2, 2]], np.float32).T)
    d = mi.Vector3f(np.array([[1, 0, 0], [0, 0, 1], [0, 0, 1]], np.float32).T)  # parallel to axes
    f = CellField(np.ones(G ** 3) * 10)
    out = volume.render_rays(f, o, d, 0.0, 10.0, 32, mi.Color3f(1.0), grid=grid)
    assert out.evaluated == 0 and np.array(out.opacity).tolist() == [0.0, 0.0, 0.0]


def test_checkpoint_keeps_the_grid(tmp_path, rng):
    per_cell = rng.exponential(1.0, G ** 3)
    grid = occupancy.OccupancyGrid(BOUND, G, threshold=0.7)
    grid.update(CellField(per_cell).density)
    path = tmp_path / "c.npz"
    checkpoint.save(path, fields.HashField(**TINY_HASH), grid=grid)
    _, meta, loaded = checkpoint.load(path)
    assert meta["occupancy"] == grid.config()
    np.testing.assert_array_equal(np.array(loaded.occupied), np.array(grid.occupied))
    assert loaded.updates == grid.updates == 1 and loaded.empty_check == grid.empty_check
    with pytest.raises(ValueError, match="resolution"):
        occupancy.OccupancyGrid(BOUND, 0)


def test_cells_no_camera_sees_are_empty_for_good():
    from mi_nerf.data import cameras
    grid = occupancy.OccupancyGrid(BOUND, G)
    # One camera on the +x axis, 4 units out, seeing a square of half-width 0.5 at the origin.
    pose = cameras.look_at((4.0, 0.0, 0.0))
    width = 32
    focal = width / 2 / (0.5 / 4.0)
    kept = grid.carve([pose], focal, width, width)
    seen = np.array(grid.seen).reshape(G, G, G)  # (z, y, x)
    centre = np.linspace(-BOUND + CELL / 2, BOUND - CELL / 2, G)
    z, y, x = np.meshgrid(centre, centre, centre, indexing="ij")
    # Cells well inside the viewing cone are seen, cells well outside are not.
    cone = np.maximum(np.abs(y), np.abs(z)) / (4.0 - x)  # tangent of the angle off the axis
    assert np.all(seen[cone < 0.5 / 4.0 - 0.05]) and not np.any(seen[cone > 0.5 / 4.0 + 0.1])
    assert kept == seen.sum() == grid.occupied_fraction() * G ** 3
    # Updates never bring them back, whatever the field says there; checkpoints keep them.
    grid.update(CellField(np.full(G ** 3, 100.0)).density)
    np.testing.assert_array_equal(np.array(grid.occupied), np.array(grid.seen))
    loaded = occupancy.OccupancyGrid.from_arrays(grid.config(), grid.arrays())
    np.testing.assert_array_equal(np.array(loaded.seen), np.array(grid.seen))


def test_carving_keeps_every_cell_of_the_object_and_empties_what_images_show_around_it():
    """A sphere (radius 0.5) seen by three cameras with its exact alpha masks: every cell
    it touches stays; every cell whose pixels in some image surely show background (by the
    cell's angular size and a pixel) goes; an all-background image empties its whole view."""
    from mi_nerf.data import cameras
    radius, dist, width = 0.5, 4.0, 64
    focal = width / 2 / 0.5  # tangent of the half field of view: 0.5
    eyes = [(dist, 0, 0), (0, dist, 0), (0, 0, dist)]
    poses = [cameras.look_at(e, up=(0, 1, 0) if e[2] else (0, 0, 1)) for e in eyes]
    pix = (np.arange(width) + 0.5 - width / 2) / focal
    rho = np.hypot(*np.meshgrid(pix, pix, indexing="ij"))  # tangent off the axis, per pixel centre
    silhouette = np.arcsin(radius / dist)
    alpha = np.where(np.arctan(rho) < silhouette + 0.71 / focal, 1.0, 0.0)  # the pixel's cone meets it
    grid = occupancy.OccupancyGrid(BOUND, G)
    kept = grid.carve(poses, focal, width, width, np.stack([alpha] * 3))
    seen = np.array(grid.seen).reshape(G, G, G)  # (z, y, x)
    lo = np.linspace(-BOUND, BOUND - CELL, G)
    z0, y0, x0 = np.meshgrid(lo, lo, lo, indexing="ij")
    nearest = np.stack([np.clip(0.0, a, a + CELL) for a in (x0, y0, z0)])
    touches = np.linalg.norm(nearest, axis=0) < radius
    assert touches.sum() > 8 and np.all(seen[touches])
    centre = np.stack([x0, y0, z0]) + CELL / 2
    surely_out = np.zeros_like(touches)
    for axis in range(3):
        along = dist - centre[axis]
        tau = np.linalg.norm(np.delete(centre, axis, 0), axis=0) / along
        margin = CELL * np.sqrt(3) / (along - CELL) + 2 / focal
        surely_out |= (np.arctan(tau - margin) > silhouette + 1 / focal) & (tau + margin < 0.5)
    assert surely_out.sum() > 0.3 * G ** 3 and not np.any(seen[surely_out])
    assert kept == seen.sum() < G ** 3 - surely_out.sum()
    # Nothing in an image: the cells in its view go, all but those its border cuts.
    grid = occupancy.OccupancyGrid(BOUND, G)
    assert grid.carve(poses[:1], focal, width, width, np.zeros((1, width, width))) > 0
    along = dist - centre[0]
    edge = np.abs(centre[1:]).max(axis=0) / along  # the image's border is at 0.5 on either axis
    margin = CELL * np.sqrt(3) / (along - CELL)
    stays = np.array(grid.seen).reshape(G, G, G)
    assert np.all(np.abs(edge[stays] - 0.5) < margin[stays])
    # Without alpha (images that are all foreground), only unseen cells go.
    grid = occupancy.OccupancyGrid(BOUND, G)
    assert grid.carve(poses, focal, width, width) == grid.carve(poses, focal, width, width,
                                                                 np.ones((3, width, width)))


def test_update_checks_occupied_cells_and_a_fraction_of_empty_ones(rng):
    per_cell = np.zeros((G, G, G))
    per_cell[2:6, 3:9, 4:8] = 3.0
    grid = occupancy.OccupancyGrid(BOUND, G, threshold=0.5, decay=0.8, empty_check=0.125)
    grid.update(CellField(per_cell.reshape(-1)).density, seed=1)
    occupied = np.array(grid.occupied)
    np.testing.assert_array_equal(occupied, per_cell.reshape(-1) > 0)
    # While the grid is young, an update checks every cell.
    assert grid.updates < occupancy.FULL_UPDATES and np.array(grid.cells_to_check(5)).all()
    grid.updates = occupancy.FULL_UPDATES
    # Density 5 everywhere now: a checked cell's estimate becomes 5, an unchecked one decays.
    grid.update(CellField(np.full(G ** 3, 5.0)).density, seed=2)
    estimate = np.array(grid.estimate)
    checked = estimate == np.float32(5.0)
    np.testing.assert_allclose(estimate[~checked], 0.8 * per_cell.reshape(-1)[~checked])
    near = np.zeros((G + 2,) * 3, bool)                    # occupied cells and their 26 neighbours
    box = (per_cell > 0)
    for dz in range(3):
        for dy in range(3):
            for dx in range(3):
                near[dz:dz + G, dy:dy + G, dx:dx + G] |= box
    near = near[1:-1, 1:-1, 1:-1].reshape(-1)
    np.testing.assert_array_equal(np.array(grid.near(mi.Bool(occupied))), near)
    assert near.sum() == 6 * 8 * 6 and np.all(checked[near])  # every one of them
    far = ~near
    fraction = checked[far].sum() / far.sum()              # and about 1/8 of the others
    assert abs(fraction - 0.125) < 4 * np.sqrt(0.125 * 0.875 / far.sum())
    # A cell that gained content comes back within a few updates.
    grid = occupancy.OccupancyGrid(BOUND, G, threshold=0.5, decay=0.8, empty_check=0.125)
    grid.update(CellField(per_cell.reshape(-1)).density, seed=1)
    grid.updates = occupancy.FULL_UPDATES
    grown = per_cell.copy()
    grown[12, 12, 12] = 3.0                                # far from the box
    cell = (12 * G + 12) * G + 12
    for k in range(64):
        grid.update(CellField(grown.reshape(-1)).density, seed=3 + k)
        if np.array(grid.occupied)[cell]:
            break
    assert np.array(grid.occupied)[cell] and k > 0


def test_updates_follow_the_schedule():
    """Every n-th step from the warm-up on, seeded by the step; before it nothing changes."""
    grid = occupancy.OccupancyGrid(BOUND, G)
    seeds = []
    done = [s for s in range(41) if grid.update_every_n_steps(
        s, lambda x: seeds.append(1) or dr.zeros(mi.Float, dr.width(x)), n=16, warmup=4)]
    assert done == [16, 32] and grid.updates == 2 and len(seeds) == 2
    assert grid.occupied_fraction() == 0.0  # an empty field empties the grid

