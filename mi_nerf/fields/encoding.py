"""Input encodings of the fields: positional (frequency) encoding, the hash grid (with a position
gradient of its own), spherical harmonics, and no encoding.

The frequency encoding of the report (and of the NeRF paper) maps each coordinate p to

    gamma(p) = (sin(2^0 pi p), cos(2^0 pi p), ..., sin(2^(L-1) pi p), cos(2^(L-1) pi p))

and the fields feed (p, gamma(p)) to the network: 3 + 6 L values for a 3-vector, in the
order p_xyz, then for each octave l: sin(2^l pi p_xyz), cos(2^l pi p_xyz).

Precision: at L=10 the argument 2^9 pi p reaches ~2400 rad inside the scene box, where a
float32 argument has lost most of its fractional part before sin() sees it. Because
2^(l-1) p is exact in binary floating point, we instead reduce
f = frac(2^(l-1) p) exactly and evaluate sin(2 pi f), cos(2 pi f) with f in [0, 1): the
features stay accurate (and finite, and bounded) for any finite position.
"""
from __future__ import annotations

import math

import drjit as dr
import mitsuba as mi


def frequency(p, n_freqs: int, include_input: bool = True) -> list:
    """Frequency encoding of a vector (``mi.Vector3f`` or a list of ``mi.Float``).

    Returns a list of ``mi.Float`` arrays: len(p) * (include_input + 2 * n_freqs) features.
    """
    comps = [p[i] for i in range(len(p))]
    out = list(comps) if include_input else []
    for level in range(n_freqs):
        scale = 2.0 ** (level - 1)  # exact power of two: 2^l pi p = 2 pi (2^(l-1) p)
        fracs = [t - dr.floor(t) for t in (c * scale for c in comps)]
        sincos = [dr.sincos(2.0 * math.pi * f) for f in fracs]
        out += [s for s, _ in sincos] + [c for _, c in sincos]
    return out


def frequency_width(dims: int, n_freqs: int, include_input: bool = True) -> int:
    """Number of features ``frequency`` returns for a ``dims``-vector."""
    return dims * (int(include_input) + 2 * n_freqs)


def identity(p) -> list:
    """No encoding (the report's ablation): the raw components as a list of ``mi.Float``."""
    return [p[i] for i in range(len(p))]


def hash_grid(levels: int, features: int, log2_table: int, base_resolution: int, max_resolution: int,
              seed: int = 0):
    """Instant-NGP's multiresolution hash encoding (``drjit.hashgrid``) of points in [0, 1]^3.

    ``levels`` grids with resolutions growing geometrically from ``base_resolution`` to
    ``max_resolution``; each stores ``features`` values per vertex in a table of at most
    2^log2_table vertices (coarse levels are dense, fine ones hashed). The output is
    levels * features trilinearly interpolated values.
    """
    from drjit.hashgrid import HashGridEncoding
    growth = (max_resolution / base_resolution) ** (1.0 / max(levels - 1, 1))
    return HashGridEncoding(mi.Float, 3, n_levels=levels, n_features_per_level=features,
                            hashmap_size=2 ** log2_table, base_resolution=base_resolution,
                            per_level_scale=growth, init_scale=1e-4, rng=dr.rng(seed))


def hash_grid_features(grid, table, u) -> list:
    """The features of ``grid`` (``hash_grid``) at points u in [0, 1]^3 (``mi.Vector3f``, (M,)),
    read from ``table`` (the grid's parameters, flat): levels * features ``mi.Float``.

    Where u carries gradients (pose refinement), their gradient with respect to u comes from
    the Jacobian J = d features / d u, formed in the same pass as the features from the corner
    values it has gathered anyway:

        f(u) = sum_c v_c prod_k w_k,c(u),  d f / d u_k = s sum_c v_c (+-1) prod_(j != k) w_j,c

    (s the level's scale, + for a corner above u along k), and evaluated with them; the
    features are returned as f(u0) + J (u - u0), u0 = u detached: the same values, and a
    backward pass that reads J instead of gathering every corner of every level again (Dr.Jit's
    AD of the interpolation weights does that, in random access for the hashed levels: the
    cost of a refined step, docs/benchmarks.md). Without gradients through u, the grid's own
    evaluation."""
    if not dr.grad_enabled(u):
        held, grid.data = grid.data, table
        try:
            return list(grid(u))
        finally:
            grid.data = held  # (inside a frozen function an outside array must not lose its last reference)
    if grid.smooth_weight_gradients or grid.align_corners or grid.dimension != 3:
        raise NotImplementedError("hash_grid_features: Instant-NGP's layout of 3-D grids only")
    n = grid.n_features_per_level
    u0 = mi.Vector3f(dr.detach(u))
    features, jacobian = [], []
    for level in range(grid.n_levels):
        scale, corners = level_corners(grid, u0, level)
        f = [mi.Float(0.0)] * n
        jac = [[mi.Float(0.0)] * 3 for _ in range(n)]
        for o, index, wk in corners:
            v = dr.gather(grid.StorageFloatXf, table, index, shape=(n, dr.width(index)))
            weight = wk[0] * wk[1] * wk[2]
            # d weight / d u_k: the other two dimensions' weights, signed, times the scale
            dw = [(scale if o[k] else -scale) * wk[(k + 1) % 3] * wk[(k + 2) % 3] for k in range(3)]
            for i in range(n):
                f[i] = dr.fma(v[i], weight, f[i])
                vi = dr.detach(v[i])
                jac[i] = [dr.fma(vi, dw[k], jac[i][k]) for k in range(3)]
        features += f
        jacobian += jac
    dr.schedule(jacobian)  # (with the features: one pass over the corners)
    du = u - u0
    return [f + j[0] * du[0] + j[1] * du[1] + j[2] * du[2] for f, j in zip(features, jacobian)]


def level_corners(grid, u, level: int):
    """(the scale s of ``level``, its 8 corners of u's cell: (the corner's offset bits o, 3 ints;
    its vertex index (M,), level offset included; the three per-axis weights w_k, whose product is
    the trilinear weight)) for ``grid`` (``hash_grid``) at u in [0, 1]^3. Vertices lie at cell
    corners half a cell off (Instant-NGP's layout): cell base floor(s u + 1/2), w_k = t_k for a
    corner above u along k, 1 - t_k below (t the position inside the cell)."""
    scale = grid._level_scale(level)
    pos = dr.fma(u, scale, 0.5)
    base = mi.Vector3u(dr.floor(pos))
    w1 = pos - mi.Vector3f(base)
    w = (1.0 - w1, w1)
    corners = []
    for corner in range(8):
        o = [(corner >> k) & 1 for k in range(3)]
        corners.append((o, grid.indexing_function(base + mi.Vector3u(o), level), [w[o[k]][k] for k in range(3)]))
    return scale, corners


def spherical_harmonics(d, degree: int) -> list:
    """Real spherical harmonics of a unit direction up to ``degree``: (degree + 1)^2 values."""
    return list(dr.sh_eval(d, degree))
