"""Input encodings of the fields: positional (frequency) encoding and no encoding.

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


def spherical_harmonics(d, degree: int) -> list:
    """Real spherical harmonics of a unit direction up to ``degree``: (degree + 1)^2 values."""
    return list(dr.sh_eval(d, degree))
