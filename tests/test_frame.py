"""The field's frame: rotations to +Z, the similarity and its inverse, boxes, framing a
bounding box, and the errors of bad frames."""
import math

import numpy as np
import pytest

from mi_nerf.data import cameras, frame
from mi_nerf.errors import InputError
from mi_nerf.data.frame import Frame


@pytest.mark.parametrize("up", [(0, 0, 1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (0, 0, -1), (0.3, -0.5, 0.8),
                                (1e-9, 0, -1)])
def test_rotation_to_z(up):
    r = frame.rotation_to_z(up)
    np.testing.assert_allclose(r @ (np.array(up) / np.linalg.norm(up)), [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def random_frame(rng):
    up = rng.normal(size=3)
    return Frame(frame.rotation_to_z(up), rng.normal(size=3) * 5.0, float(rng.uniform(0.1, 10.0)))


def test_similarity_round_trips(rng):
    f = random_frame(rng)
    np.testing.assert_allclose(f.matrix @ f.inverse, np.eye(4), atol=1e-12)
    g = Frame.from_matrix(f.matrix)
    np.testing.assert_allclose(g.matrix, f.matrix, atol=1e-12)
    assert g.scale == pytest.approx(f.scale)
    x = rng.normal(size=(5, 3))
    xf = (f.matrix @ np.c_[x, np.ones(5)].T).T[:, :3]
    np.testing.assert_allclose(f.points_to_world(xf), x, atol=1e-12)
    np.testing.assert_allclose(f.up, f.rotation.T @ [0, 0, 1])


def test_poses_map_rays_onto_rays(rng):
    """A world camera's ray o + t d is the field camera's ray o_f + (s t) d_f: the same
    points, with field distances s times the world's."""
    f = random_frame(rng)
    c2w = cameras.look_at(rng.normal(size=3) * 3 + 6, target=rng.normal(size=3))
    field = f.poses_to_field(c2w)
    r = field[:3, :3]
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)   # still a rigid pose
    np.testing.assert_allclose(f.poses_to_world(field), c2w, atol=1e-12)
    d_cam = np.array([0.1, -0.2, -1.0])
    d_cam /= np.linalg.norm(d_cam)
    for t in (0.5, 3.0):
        world_point = c2w[:3, 3] + t * c2w[:3, :3] @ d_cam
        field_point = field[:3, 3] + f.scale * t * field[:3, :3] @ d_cam
        np.testing.assert_allclose((f.matrix @ [*world_point, 1.0])[:3], field_point, atol=1e-9)
    stack = f.poses_to_field(np.stack([c2w, c2w]))
    np.testing.assert_allclose(stack[1], field)


def test_box_maps_onto_the_fields_box():
    f = Frame.from_box([9.0, 1.0, -3.0], [11.0, 5.0, -1.0], up=(0, 1, 0))
    assert f.scale == pytest.approx(frame.BOX / 2.0)   # the larger half size, 2
    lo, hi = f.box()
    np.testing.assert_allclose(0.5 * (lo + hi), [10.0, 3.0, -2.0])
    np.testing.assert_allclose(hi - lo, 4.0)               # a cube: the field's box is one
    np.testing.assert_allclose(f.up, [0, 1, 0], atol=1e-12)
    assert Frame.from_box([-1.5] * 3, [1.5] * 3).is_identity


@pytest.mark.parametrize("up", [(0, 0, 1), (0, 1, 0), (-1, 0, 0)])
def test_fit_box_frames_the_whole_box(rng, up):
    """Every hemisphere camera of the fitted frame sees all eight corners of the scene's box,
    and the box lies within [near, far] of every camera."""
    lo, hi = np.array([0.25, 0.2, 0.06]), np.array([0.74, 0.72, 0.93])
    half_fov = 0.5 * cameras.DEFAULT_CAMERA_ANGLE_X
    cube_lo, cube_hi, near, far = frame.fit_box(lo, hi, half_fov, up)
    f = Frame.from_box(cube_lo, cube_hi, up)
    assert near * f.scale == pytest.approx(frame.NEAR) and far * f.scale == pytest.approx(frame.FAR)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    assert np.all(corners >= cube_lo) and np.all(corners <= cube_hi)
    tan = math.tan(half_fov)
    widest = 0.0
    for c2w in f.poses_to_world(np.stack(cameras.hemisphere_poses(20, frame.RADIUS, rng))):
        p = (np.linalg.inv(c2w) @ np.c_[corners, np.ones(8)].T).T[:, :3]
        depth = -p[:, 2]
        assert np.all((depth > near) & (depth < far))
        ndc = p[:, :2] / depth[:, None] / tan                   # [-1, 1] across the image
        assert np.all(np.abs(ndc) < 1.0)
        widest = max(widest, np.ptp(ndc[:, 0]) / 2.0)
    assert widest > 0.5          # framed, not lost in a corner


@pytest.mark.parametrize("text, expected", [("+y", (0, 1, 0)), ("y", (0, 1, 0)), ("-Z", (0, 0, -1)),
                                            ("0, 2, 0", (0, 1, 0))])
def test_parse_up(text, expected):
    np.testing.assert_allclose(frame.parse_up(text), expected)


@pytest.mark.parametrize("text", ["w", "0,0", "0,0,0", "nan,1,0", ""])
def test_parse_up_errors(text):
    with pytest.raises(InputError, match="--up"):
        frame.parse_up(text)


@pytest.mark.parametrize("matrix", [np.diag([1.0, 2.0, 1.0, 1.0]), np.diag([-1.0, 1.0, 1.0, 1.0]),
                                    np.full((4, 4), np.nan), np.eye(3)])
def test_bad_frames_are_named(matrix):
    with pytest.raises(InputError, match="ckpt.npz.*world_to_field"):
        Frame.from_json({"world_to_field": matrix.tolist()}, "ckpt.npz")
    with pytest.raises(InputError, match="ckpt.npz: frame must be"):
        Frame.from_json({"matrix": 1}, "ckpt.npz")
    assert Frame.from_json(None, "x").is_identity
