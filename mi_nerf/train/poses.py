"""Pose refinement: a learned correction per training view, applied to its rays.

Real poses (COLMAP's, a phone's) are off by a fraction of a degree and a few millimetres;
a field trained on them blurs every edge. As nerfstudio's camera optimiser does (SO3xR3),
each view i gets a 6-vector (omega_i, tau_i), zero at the start, learned with the field
by Dr.Jit's AD through the whole step. It turns the camera about a pivot p_i and moves it:

    R_i' = exp([omega_i]x) R_i,        o_i' = p_i + exp([omega_i]x) (o_i - p_i) + tau_i

so a ray (o, d) of view i becomes (o', exp([omega_i]x) d): the sample positions
x = o' + t d' and the shading direction follow the correction. (omega, tau) are in the
field's frame (field units). The pivot is the point of the view's optical axis nearest the
field's centre (``pivots``; the camera's centre where that lies behind it): turned about
it, the object stays in place in the image and only the view angle changes, while tau
shifts the object across the image. Turned about the camera's own centre instead, a
rotation shifts the image as a translation of distance times angle does: the two
corrections fight along a narrow valley that Adam's per-coordinate steps do not follow
(recovery was half as far in the same time). A small penalty, ``rotation_penalty`` |omega| +
``translation_penalty`` |tau| averaged over views (nerfstudio's: norms, not their squares),
keeps the corrections from wandering where the images say nothing: its pull does not fade
near zero, so a view stays where it is given unless its images pull harder than the weight.
Training raises the weights from 0 to theirs over the budget (``schedule.pose_penalty_share``):
while the field is still a fog, a view's images pull on it weakly, and the full weights would
hold a large error back.

The scene and all its cameras can move together at no cost (a gauge freedom): refined poses
are compared with given ones after a similarity that aligns their centres (``align``,
Umeyama's least squares with scale), as BARF and nerfstudio evaluate. The checkpoint's frame
includes that alignment (``step.Trainer.save``), so a refined field renders and exports in
the data's coordinates, and held-out views start from their given poses mapped into it.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi
import numpy as np

NAME = "poses"   # the parameter's name in the optimiser and the checkpoint
# Where exp's closed form loses float32 precision (theta^2 below this), its series:
# sin(t)/t = 1 - t^2/6 + t^4/120, (1 - cos t)/t^2 = 1/2 - t^2/24 + t^4/720 (error < 1e-12).
_SERIES_BELOW = 1e-4
# The penalty's smoothing of |v| at zero (radians, field units): 6e-5 degrees, far below any
# error that matters.
_NORM_EPS = 1e-6


def initial(views: int) -> mi.TensorXf:
    """Zero corrections, (views, 6): omega (axis times angle, radians), then tau."""
    return dr.zeros(mi.TensorXf, (views, 6))


def rotate(omega: mi.Vector3f, v: mi.Vector3f) -> mi.Vector3f:
    """exp([omega]x) v by Rodrigues' formula, v + A omega x v + B omega x (omega x v),
    with A = sin(theta)/theta, B = (1 - cos theta)/theta^2, theta = |omega|; smooth (and
    differentiable) through omega = 0."""
    t2 = dr.squared_norm(omega)
    small = t2 < _SERIES_BELOW
    t2c = dr.maximum(t2, _SERIES_BELOW)   # the closed form's branch never sees theta -> 0
    theta = dr.sqrt(t2c)
    a = dr.select(small, 1.0 - t2 * (1.0 / 6.0) + t2 * t2 * (1.0 / 120.0), dr.sin(theta) / theta)
    b = dr.select(small, 0.5 - t2 * (1.0 / 24.0) + t2 * t2 * (1.0 / 720.0), (1.0 - dr.cos(theta)) / t2c)
    wv = dr.cross(omega, v)
    return v + a * wv + b * dr.cross(omega, wv)


def pivots(c2w) -> np.ndarray:
    """(N, 3) each pose's pivot: the point of its optical axis nearest the origin (the
    field's centre), or its centre where that point lies behind the camera."""
    c2w = np.asarray(c2w, np.float64)
    o, forward = c2w[:, :3, 3], -c2w[:, :3, 2]
    depth = np.maximum(-np.einsum("ni,ni->n", o, forward), 0.0)
    return o + depth[:, None] * forward


def correct(correction: mi.TensorXf, pivot: mi.Float, origin, direction, image):
    """The rays (origin ``mi.Point3f`` (R,), unit direction ``mi.Vector3f`` (R,)) of training
    images ``image`` (``mi.UInt32`` (R,)) moved by those views' ``correction`` (V, 6) about
    their pivots (``pivot``: V * 3 values, ``pivots`` flattened): (p + exp([omega]x) (o - p)
    + tau, exp([omega]x) d). Differentiable in ``correction``."""
    flat = correction.array
    c = [dr.gather(mi.Float, flat, image * 6 + k) for k in range(6)]
    omega, tau = mi.Vector3f(c[0], c[1], c[2]), mi.Vector3f(c[3], c[4], c[5])
    p = dr.gather(mi.Vector3f, pivot, image)
    o = p + rotate(omega, mi.Vector3f(origin) - p) + tau
    return mi.Point3f(o), rotate(omega, mi.Vector3f(direction))


def penalty(correction: mi.TensorXf, rotation_weight: float, translation_weight: float) -> mi.Float:
    """rotation_weight * mean |omega| + translation_weight * mean |tau| (width 1; radians and
    field units), each norm smoothed as sqrt(|v|^2 + eps^2) - eps (``_NORM_EPS``): its
    gradient is v / |v| away from zero and 0 at zero, where |v|'s is undefined (and Dr.Jit's
    NaN: every correction starts there)."""
    views = correction.shape[0]
    flat = correction.array
    index = dr.arange(mi.UInt32, views) * 6
    c = [dr.gather(mi.Float, flat, index + k) for k in range(6)]

    def norm(x, y, z):
        return dr.sqrt(x * x + y * y + z * z + _NORM_EPS ** 2) - _NORM_EPS

    rot = dr.sum(norm(c[0], c[1], c[2]))
    trans = dr.sum(norm(c[3], c[4], c[5]))
    return (rot * rotation_weight + trans * translation_weight) * (1.0 / views)


def rotation_matrix(omega) -> np.ndarray:
    """exp([omega]x) (3, 3), float64 (Rodrigues)."""
    omega = np.asarray(omega, np.float64)
    theta = float(np.linalg.norm(omega))
    k = np.array([[0, -omega[2], omega[1]], [omega[2], 0, -omega[0]], [-omega[1], omega[0], 0]])
    if theta < 1e-12:
        return np.eye(3) + k
    return np.eye(3) + math.sin(theta) / theta * k + (1 - math.cos(theta)) / theta ** 2 * k @ k


def apply(c2w, correction) -> np.ndarray:
    """Poses (N, 4, 4) moved by corrections (N, 6) about their ``pivots``, float64: what
    ``correct`` does to their rays."""
    out = np.array(c2w, np.float64, copy=True)
    correction = np.asarray(correction, np.float64).reshape(len(out), 6)
    for pose, c, p in zip(out, correction, pivots(c2w)):
        r = rotation_matrix(c[:3])
        pose[:3, :3] = r @ pose[:3, :3]
        pose[:3, 3] = p + r @ (pose[:3, 3] - p) + c[3:]
    return out


def perturb(c2w, degrees: float, fraction: float, rng: np.random.Generator, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Poses (N, 4, 4) each turned by ``degrees`` about a random axis through its centre and
    moved by ``fraction`` of its distance from ``centre`` in a random direction (a benchmark's
    pose noise, float64)."""
    out = np.array(c2w, np.float64, copy=True)
    for pose in out:
        axis, shift = rng.normal(size=3), rng.normal(size=3)
        distance = float(np.linalg.norm(pose[:3, 3] - np.asarray(centre, np.float64)))
        pose[:3, :3] = rotation_matrix(axis / np.linalg.norm(axis) * math.radians(degrees)) @ pose[:3, :3]
        pose[:3, 3] += shift / np.linalg.norm(shift) * fraction * distance
    return out


def align(src, dst) -> np.ndarray:
    """The similarity (4, 4; x -> s R x + t) that best maps the centres of poses ``src``
    (N, 4, 4) onto those of ``dst`` in the least-squares sense (Umeyama 1991). With fewer
    than three cameras, or centres on a line, the identity."""
    a, b = np.asarray(src, np.float64)[:, :3, 3], np.asarray(dst, np.float64)[:, :3, 3]
    if len(a) < 3:
        return np.eye(4)
    ma, mb = a.mean(0), b.mean(0)
    qa, qb = a - ma, b - mb
    var = float((qa * qa).sum()) / len(a)
    u, sv, vt = np.linalg.svd(qb.T @ qa / len(a))
    if var < 1e-12 or sv[1] < 1e-9 * max(sv[0], 1e-30):
        return np.eye(4)
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt)) or 1.0])
    r = u @ sign @ vt
    s = float(np.trace(np.diag(sv) @ sign)) / var
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = s * r, mb - s * r @ ma
    return m


def transform(similarity, c2w) -> np.ndarray:
    """Poses (N, 4, 4) under a similarity (4, 4): centres mapped, rotations turned (rigid)."""
    m = np.asarray(similarity, np.float64)
    s = float(np.cbrt(np.linalg.det(m[:3, :3])))
    out = np.array(c2w, np.float64, copy=True)
    out[:, :3, :3] = (m[:3, :3] / s) @ out[:, :3, :3]
    out[:, :3, 3] = out[:, :3, 3] @ m[:3, :3].T + m[:3, 3]
    return out


def errors(c2w, truth) -> tuple:
    """(rotation error in degrees (N,), translation error (N,), in the poses' units) of poses
    against the true ones, as they are (align them first)."""
    a, b = np.asarray(c2w, np.float64), np.asarray(truth, np.float64)
    rel = np.einsum("nji,njk->nik", a[:, :3, :3], b[:, :3, :3])
    cos = (np.trace(rel, axis1=1, axis2=2) - 1.0) * 0.5
    skew = rel - np.swapaxes(rel, 1, 2)   # 2 sin(theta) [axis]x: precise for small angles
    sin = 0.5 * np.linalg.norm(np.stack([skew[:, 2, 1], skew[:, 0, 2], skew[:, 1, 0]], 1), axis=1)
    return np.degrees(np.arctan2(sin, cos)), np.linalg.norm(a[:, :3, 3] - b[:, :3, 3], axis=1)
