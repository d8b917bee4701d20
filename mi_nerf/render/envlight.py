"""An environment light to learn, for data that records no light (a capture): a low-resolution
lat-long map of radiance, and the samples that tie it to the shading of surface points.

The map is Mitsuba's ``envmap``'s: ``HEIGHT`` x ``WIDTH`` texels of RGB radiance, which its
``envmap`` interpolates bilinearly between texel centres at u = (i + 1/2) / WIDTH (column i)
and t = j / (HEIGHT - 1) (row j: the first and last rows are the poles), for a direction v in
the map's own frame (y up) at u = atan2(v.x, -v.z) / 2 pi (mod 1), t = acos(v.y) / pi. Here a
direction takes its nearest texel's value (``bins``); the map's ``to_world`` turns its y axis
to the data's up, so that its rows are elevations. Texel b spans ``solid_angles()[b]``.

``samples`` takes, per surface point x with normal n, the pieces of the shading that do not
depend on the light, so that for any map E (a value per texel b)

    S(x) = field_s(x) + sum_b vis_b E_b,   vis_b = T(x, w_b) max(0, n . w_b) omega_b / pi,
    R(x) = field_r(x) + coat E[bin(w_r)]     (w_r the coat's mirror direction),

S the radiance a white Lambertian surface reflects, by quadrature over the texels' centres w_b
(their solid angles omega_b; T the field's transmittance: its own shadow): every texel is
seen by every point, so a sun, one bright texel, shades all of them without noise (cosine
sampling, 16 directions a point, missed it at most points); R the clear coat's reflection
(``irradiance.coat``'s mirror direction, coat = F T), field_* the emissive field's
radiance along the same directions (the indirect light, as ``irradiance`` takes it); S_T
alike from field_t and vis_t = vis_b t(n . w_b) (what a clear coat lets through:
``lobes.through``). The fit
(``train.materials``) then learns E with the albedo, a regression bilinear in both.
"""
from __future__ import annotations

from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from .irradiance import CHUNK, incoming, lifted
from .lobes import mirror, through
from .normals import LIFT_STEPS

WIDTH, HEIGHT = 16, 8


def to_world(up) -> np.ndarray:
    """(4, 4) a rotation that takes the map's y axis to the unit vector ``up``."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    helper = np.array([0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(up, helper)
    x /= np.linalg.norm(x)
    z = np.cross(x, up)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, up, z], axis=1)
    return m


def bins(d, up, width: int = WIDTH, height: int = HEIGHT):
    """The texel (``mi.UInt32``, row-major) of each world direction ``d`` (unit)."""
    r = to_world(up)[:3, :3].T.astype(np.float32)   # world -> the map's frame
    v = mi.Matrix3f(r) @ mi.Vector3f(d)
    u = dr.atan2(v.x, -v.z) * dr.inv_two_pi
    u = u - dr.floor(u)
    t = dr.safe_acos(v.y) * dr.inv_pi
    col = dr.minimum(mi.UInt32(u * width), width - 1)
    row = dr.minimum(mi.UInt32(t * (height - 1) + 0.5), height - 1)
    return row * width + col


def directions(up, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """(height * width, 3) the world direction of each texel's centre."""
    t, u = np.meshgrid(np.arange(height) / (height - 1), (np.arange(width) + 0.5) / width, indexing="ij")
    theta, phi = np.pi * t.ravel(), 2.0 * np.pi * u.ravel()
    local = np.stack([np.sin(theta) * np.sin(phi), np.cos(theta), -np.sin(theta) * np.cos(phi)], -1)
    return local @ to_world(up)[:3, :3].T


def solid_angles(width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """(height * width,) steradians of each texel (they sum to 4 pi)."""
    edges = np.pi * np.clip((np.arange(height + 1) - 0.5) / (height - 1), 0.0, 1.0)
    rows = 2.0 * np.pi / width * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    return np.repeat(rows, width)


def samples(renderer, x, normal, view, seed: int = 0, up=(0.0, 0.0, 1.0)) -> dict:
    """The light-free pieces of S and R at world points ``x`` (normals ``normal``, seen along
    unit ``view``; the map's ``up``): field_s, field_t, field_r (``mi.Color3f`` (M,)); vis_s,
    vis_t ((M B,), B = ``WIDTH`` x ``HEIGHT``: point i's texel b at i B + b); bin_r, coat_r ((M,):
    the texel of each point's mirror direction and its weight F T); and texels B."""
    texels = WIDTH * HEIGHT
    centres = directions(up)
    weight = mi.Float((solid_angles() / np.pi).astype(np.float32))
    empty = mi.load_dict({"type": "scene"})
    m = dr.width(x)
    out = {key: [] for key in ("field_s", "vis_s", "field_t", "vis_t", "field_r", "bin_r", "coat_r")}
    chunk, lift = max(1, CHUNK // 4), LIFT_STEPS * renderer.step
    for start in range(0, m, chunk):
        n = min(chunk, m - start)
        # S: every texel's centre, its solid angle times cos / pi (the sphere's quadrature).
        copy = dr.arange(mi.UInt32, n * texels) // texels
        texel = dr.arange(mi.UInt32, n * texels) % texels
        it, ns = lifted(x, normal, copy + start, lift)
        d = dr.gather(mi.Vector3f, mi.Vector3f(centres.T.astype(np.float32)), texel)
        cos = dr.dot(ns, d)
        w = dr.select(cos > 0, cos * dr.gather(mi.Float, weight, texel), 0.0)
        field, opacity = _looking(renderer, empty, it, d, cos > 0, seed)
        _gathered(out, "s", n, copy, w * field, w * (1.0 - opacity), None)
        w = w * through(cos)
        _gathered(out, "t", n, copy, w * field, w * (1.0 - opacity), None)
        # R: the coat's mirror direction.
        copy = dr.arange(mi.UInt32, n)
        it, ns = lifted(x, normal, copy + start, lift)
        d, w, valid = mirror(ns, -dr.gather(mi.Vector3f, view, copy + start))
        field, opacity = _looking(renderer, empty, it, d, valid, seed)
        _gathered(out, "r", n, copy, w * field, w * (1.0 - opacity), bins(d, up))
    joined = {key: np.concatenate(v) for key, v in out.items()}
    color = lambda a: mi.Color3f(np.ascontiguousarray(a.T, np.float32))  # noqa: E731
    return dict(field_s=color(joined["field_s"]), field_t=color(joined["field_t"]), field_r=color(joined["field_r"]),
                vis_s=mi.Float(joined["vis_s"]), vis_t=mi.Float(joined["vis_t"]), bin_r=mi.UInt32(joined["bin_r"]),
                coat_r=mi.Float(joined["coat_r"]), texels=texels)


def _looking(renderer, empty, it, d, active, seed):
    """(the emissive field's radiance, its opacity) along ``d`` from ``it`` where ``active``."""
    field, opacity, _, _ = incoming(renderer, empty, it, d, seed)
    return dr.select(active, field, 0.0), dr.select(active, opacity, 1.0)


def _gathered(out: dict, kind: str, n: int, copy, field, vis, texels) -> None:
    """Append one pass's per-point sums of ``field`` and per-sample ``vis`` (and ``texels``)."""
    sums = dr.zeros(mi.Color3f, n)
    dr.scatter_add(sums, field, copy)
    dr.eval(sums, vis)
    out[f"field_{kind}"].append(np.array(sums).T)   # (n, 3)
    out[{"s": "vis_s", "t": "vis_t"}.get(kind, "coat_r")].append(np.array(vis))
    if texels is not None:
        out["bin_r"].append(np.array(texels))


def shade(env, take: dict, idx) -> tuple:
    """(S, S_T, R) (``mi.Color3f``) of the points ``idx`` of ``samples``' output ``take`` under
    the map ``env`` (``mi.Color3f`` of one value per texel)."""
    texels = take["texels"]
    lane = dr.arange(mi.UInt32, dr.width(idx) * texels)   # (point, texel) pairs, a point's in a block
    point, texel = lane // texels, lane % texels
    at, light = dr.gather(mi.UInt32, idx, point) * texels + texel, dr.gather(mi.Color3f, env, texel)
    s, t = (dr.gather(mi.Color3f, take[f"field_{k}"], idx)
            + dr.block_sum(dr.gather(mi.Float, take[f"vis_{k}"], at) * light, texels) for k in "st")
    r = dr.gather(mi.Color3f, take["field_r"], idx) + dr.gather(mi.Float, take["coat_r"], idx) * dr.gather(
        mi.Color3f, env, dr.gather(mi.UInt32, take["bin_r"], idx))
    return s, t, r


def to_world_up(xml) -> np.ndarray:
    """The up (3,) of a map written by ``scene_xml`` (its to_world's y axis)."""
    import re
    values = re.search(r'matrix value="([^"]+)"', Path(xml).read_text()).group(1)
    return np.array([float(v) for v in values.split()]).reshape(4, 4)[:3, 1]


def scene_xml(exr_name: str, up) -> str:
    """A Mitsuba scene holding the map ``exr_name`` (beside it) as an ``envmap``."""
    m = " ".join(f"{v:.9g}" for v in to_world(up).ravel())
    return (f'<scene version="3.0.0">\n    <emitter type="envmap">\n        <string name="filename" '
            f'value="{exr_name}"/>\n        <transform name="to_world"><matrix value="{m}"/></transform>\n'
            '    </emitter>\n</scene>\n')
