"""Alpha compositing of samples along rays (volume rendering quadrature).

For the S samples of a ray with densities sigma_i >= 0, intervals delta_i and colours c_i:

    alpha_i = 1 - exp(-sigma_i delta_i)
    T_i     = prod_{j<i} (1 - alpha_j) = exp(-sum_{j<i} sigma_j delta_j)
    w_i     = T_i alpha_i
    C       = sum_i w_i c_i + (1 - sum_i w_i) c_background
    depth   = sum_i w_i t_i,   opacity = sum_i w_i = 1 - T_S

Transmittance comes from an exclusive per-ray prefix sum of the optical depths, which is
exact for zero densities, gives T = 0 exactly behind an opaque wall, and has no 0 * inf:
densities are clamped to ``MAX_DENSITY`` so sigma * delta stays finite.
"""
from __future__ import annotations

from dataclasses import dataclass

import drjit as dr
import mitsuba as mi

MAX_DENSITY = 1e12  # per scene unit; exp(-1e12 * delta) is 0 for any delta above ~1e-10


@dataclass
class Composited:
    rgb: "mi.Color3f"      # (R,)
    depth: "mi.Float"      # (R,) expected distance along the ray (0 where nothing is hit)
    opacity: "mi.Float"    # (R,) in [0, 1]
    weights: "mi.Float"    # (R*S,) w_i (None for packed samples)
    evaluated: int = 0     # field evaluations it took (set by volume.render_rays)
    generated: int = 0     # samples placed along the rays
    colored: int = 0       # of the evaluations, those that included the colour network
    distortion: "mi.Float" = None  # (R,) Mip-NeRF 360's distortion of the weights, where asked


def weights(sigma, delta, per_ray: int) -> "mi.Float":
    """w_i = T_i (1 - exp(-sigma_i delta_i)) for samples laid out ray-major."""
    tau = dr.minimum(dr.maximum(sigma, 0.0), MAX_DENSITY) * delta
    transmittance = dr.exp(-dr.block_prefix_sum(tau, per_ray))
    return transmittance * (1.0 - dr.exp(-tau))


def composite(sigma, rgb, t, delta, per_ray: int, background) -> Composited:
    """Composite per-sample (sigma, rgb) into per-ray colour, depth and opacity.

    Args: sigma, t, delta ``mi.Float`` (R*S,); rgb ``mi.Color3f`` (R*S,); background
    ``mi.Color3f`` of width 1 or R.
    """
    acc, depth, opacity, w = accumulate(sigma, (rgb[0], rgb[1], rgb[2]), t, delta, per_ray)
    return Composited(rgb=mi.Color3f(*acc) + (1.0 - opacity) * background, depth=depth, opacity=opacity,
                      weights=w)


def accumulate(sigma, values, t, delta, per_ray: int):
    """(tuple of per-ray sums sum_i w_i c_i, one per channel of ``values``; depth; opacity;
    the weights w_i) of samples laid out ray-major (``per_ray`` each): the dense
    counterpart of ``accumulate_packed``. values: a tuple of ``mi.Float`` (R*S,)."""
    w = weights(sigma, delta, per_ray)
    acc = tuple(dr.block_sum(w * c, per_ray) for c in values)
    return acc, dr.block_sum(w * t, per_ray), dr.block_sum(w, per_ray), w


# ---------------------------------------------------------------------- packed samples
#
# Samples of ray r at entries offset[r] .. offset[r] + count[r] - 1 (``march``). Each ray
# is composited by one loop lane, front to back, summing its optical depth sequentially
# (so the float32 error grows with the samples of one ray, never with the batch), and
# stops once its transmittance falls below ``stop`` (early termination: what lies behind
# has weight below ``stop``).
#
# The derivatives come from a second loop rather than from AD through the first (as in
# Instant-NGP). The loop's outputs are A = sum_i w_i c_i, D = sum_i w_i t_i and
# O = sum_i w_i. With g_A, g_D, g_O their gradients and v_i = g_A . c_i + g_D t_i + g_O,
# L = sum_i w_i v_i; since dw_i/dtau_i = T_{i+1} and dw_j/dtau_i = -w_j for j > i,
#
#     dL/dc_i = w_i g_A,    dL/dsigma_i = delta_i (T_{i+1} v_i - sum_{j>i} w_j v_j)
#
# with sum_{j>i} w_j v_j = S - sum_{j<=i} w_j v_j and S = g_A . A + g_D D + g_O O taken
# from the forward pass's outputs.


def _sample(sigma, t, delta, idx, tau_sum):
    """One step of the loops: (sigma_i, tau_i, T_{i+1} optical depth, w_i, t_i)."""
    s = dr.gather(mi.Float, sigma, idx)
    tau = dr.minimum(dr.maximum(s, 0.0), MAX_DENSITY) * dr.gather(mi.Float, delta, idx)
    w = dr.exp(-tau_sum) * (1.0 - dr.exp(-tau))
    return s, tau, tau_sum + tau, w, dr.gather(mi.Float, t, idx)


def packed_weights(sigma, samples, stop: float = 0.0) -> "mi.Float":
    """w_i = T_i (1 - exp(-sigma_i delta_i)) of every packed sample (0 behind the stop and
    in padding), with the loop of ``composite_packed``; not differentiated."""
    with dr.suspend_grad():
        sigma = dr.detach(sigma)
        w_out = dr.zeros(mi.Float, dr.width(samples.t))
        n = dr.width(samples.offset)

        def body(j, tau_sum):
            idx = samples.offset + j
            _, _, tau_sum, w, _ = _sample(sigma, samples.t, samples.delta, idx, tau_sum)
            dr.scatter(w_out, w, idx)
            return j + 1, tau_sum

        dr.while_loop((dr.zeros(mi.UInt32, n), dr.zeros(mi.Float, n)),
                      lambda j, tau_sum: (j < samples.count) & (dr.exp(-tau_sum) > stop), body, label="weights")
        return w_out


def stop_counts(sigma, samples, stop: float) -> "mi.UInt32":
    """Per ray, how many of its packed samples the compositing loop visits before the
    transmittance falls to ``stop``: sample i counts while T_i > stop. Not differentiated."""
    with dr.suspend_grad():
        sigma = dr.detach(sigma)

        def body(j, tau_sum):
            _, _, tau_sum, _, _ = _sample(sigma, samples.t, samples.delta, samples.offset + j, tau_sum)
            return j + 1, tau_sum

        n = dr.width(samples.offset)
        count, _ = dr.while_loop((dr.zeros(mi.UInt32, n), dr.zeros(mi.Float, n)),
                                 lambda j, tau_sum: (j < samples.count) & (dr.exp(-tau_sum) > stop), body,
                                 label="stop_counts")
        return count


def depth_to_target(sigma, samples, tau, target):
    """The rays' optical depth ``tau`` (R,) carried on over their packed samples until it
    reaches ``target`` (R,): (the new tau, whether it reached it, the distance t of the sample
    where it did, 0 where not). Free flights and shadow rays (``flight.optical_depth``), a few
    samples at a time; not differentiated."""
    with dr.suspend_grad():
        sigma = dr.detach(sigma)

        def body(j, tau_sum):
            _, _, tau_sum, _, _ = _sample(sigma, samples.t, samples.delta, samples.offset + j, tau_sum)
            return j + 1, tau_sum

        j, tau = dr.while_loop((dr.zeros(mi.UInt32, dr.width(tau)), mi.Float(tau)),
                               lambda j, tau_sum: (j < samples.count) & (tau_sum < target), body,
                               label="depth_to_target")
        reached = (tau >= target) & (j > 0)
        return tau, reached, dr.gather(mi.Float, samples.t, samples.offset + j - 1, reached)


def _front_to_back(sigma, values, t, delta, offset, count, stop, state=None, distortion=None):
    """The compositing loop: (optical depth sum_i tau_i, per-channel sums sum_i w_i c_i,
    sum_i w_i t_i) per ray over its samples offset .. offset + count - 1, while T > stop,
    going on from ``state`` (those three, of the ray's samples before these) or from 0.
    With ``distortion`` = (u, du), the samples' coordinates and intervals the distortion is
    measured in, also (sum_i w_i, sum_i w_i u_i, the distortion defined below)."""
    n = dr.width(offset)
    zeros = lambda: dr.zeros(mi.Float, n)  # noqa: E731

    def body(j, tau_sum, acc, depth, *more):
        idx = offset + j
        _, _, tau_sum, w, t_i = _sample(sigma, t, delta, idx, tau_sum)
        acc = tuple(a + w * dr.gather(mi.Float, c, idx) for a, c in zip(acc, values))
        if distortion is not None:  # the pairs (i, j < i) twice, and the sample with itself
            w_sum, wu_sum, dist = more
            u_i, du_i = (dr.gather(mi.Float, a, idx) for a in distortion)
            dist = dist + w * (2.0 * (u_i * w_sum - wu_sum) + w * du_i * (1.0 / 3.0))
            more = w_sum + w, wu_sum + w * u_i, dist
        return j + 1, tau_sum, acc, depth + w * t_i, *more

    if state is None:
        state = zeros(), tuple(zeros() for _ in values), zeros()
    more = (zeros(), zeros(), zeros()) if distortion is not None else ()
    out = dr.while_loop((dr.zeros(mi.UInt32, n), *state, *more),
                        lambda j, tau_sum, *rest: (j < count) & (dr.exp(-tau_sum) > stop), body,
                        label="composite")
    return out[1:]


def continue_packed(sigma, values, samples, stop: float, state):
    """``accumulate_packed``'s loop over the next packed samples of the rays, going on from
    ``state`` = (optical depth, tuple of channel sums, depth sum) per ray of the samples
    before them (rendering, a few samples at a time); the new state. Not differentiated."""
    with dr.suspend_grad():
        return _front_to_back(sigma, tuple(values), samples.t, samples.delta, samples.offset, samples.count,
                              stop, state)


class _PackedAccumulate(dr.CustomOp):
    """(sum_i w_i c_i for each channel c, sum_i w_i t_i, 1 - T[, distortion]) per ray of
    packed samples."""

    def eval(self, sigma, values, t, delta, offset, count, stop, distortion):
        self.inputs = sigma, values, t, delta, offset, count, stop, distortion
        out = _front_to_back(sigma, values, t, delta, offset, count, stop, distortion=distortion)
        tau_sum, acc, depth = out[:3]
        self.outputs = acc, depth, 1.0 - dr.exp(-tau_sum)
        if distortion is not None:
            self.w_sum, self.wu_sum = out[3], out[4]
            self.outputs += (out[5],)
        return self.outputs

    def backward(self):
        sigma, values, t, delta, offset, count, stop, distortion = self.inputs
        g_acc, g_depth, g_opacity, *g_dist = self.grad_out()
        acc, depth, opacity, *dist = self.outputs
        # S = sum_i w_i v_i: the outputs are linear in the weights, the distortion quadratic.
        total = g_depth * depth + g_opacity * opacity
        for g, a in zip(g_acc, acc):
            total += g * a
        if distortion is not None:
            g_dist, w_total, wu_total = g_dist[0], self.w_sum, self.wu_sum
            total += 2.0 * g_dist * dist[0]
        d_sigma = dr.zeros(mi.Float, dr.width(sigma))
        d_values = tuple(dr.zeros(mi.Float, dr.width(sigma)) for _ in values)
        n = dr.width(offset)

        def body(j, tau_sum, partial, *before):
            idx = offset + j
            s, tau, tau_sum, w, t_i = _sample(sigma, t, delta, idx, tau_sum)
            v = g_depth * t_i + g_opacity
            for g, c, d_c in zip(g_acc, values, d_values):
                v += g * dr.gather(mi.Float, c, idx)
                dr.scatter(d_c, g * w, idx)
            if distortion is not None:
                # dL/dw_i = 2 sum_k w_k |u_i - u_k| + 2/3 w_i du_i, from the sums before i
                # and the totals
                w_before, wu_before = before
                u_i, du_i = (dr.gather(mi.Float, a, idx) for a in distortion)
                d_dist = 2.0 * (2.0 * (u_i * w_before - wu_before) + wu_total - u_i * w_total)
                v += g_dist * (d_dist + w * du_i * (2.0 / 3.0))
                before = w_before + w, wu_before + w * u_i
            partial = partial + w * v
            d_tau = dr.exp(-tau_sum) * v - (total - partial)
            unclamped = (s >= 0.0) & (s <= MAX_DENSITY)
            dr.scatter(d_sigma, dr.select(unclamped, d_tau * dr.gather(mi.Float, delta, idx), 0.0), idx)
            return j + 1, tau_sum, partial, *before

        dr.while_loop((dr.zeros(mi.UInt32, n), *(dr.zeros(mi.Float, n) for _ in range(2 if distortion is None else 4))),
                      lambda j, tau_sum, *rest: (j < count) & (dr.exp(-tau_sum) > stop), body,
                      label="composite_backward")
        self.set_grad_in("sigma", d_sigma)
        self.set_grad_in("values", d_values)

    def name(self):
        return "composite_packed"


def accumulate_packed(sigma, values, samples, stop: float = 0.0, distortion=False):
    """(tuple of per-ray sums sum_i w_i c_i, one per channel of ``values``; depth; opacity
    [; distortion]) of packed samples (``march.PackedSamples``), front to back, stopping
    where the transmittance falls below ``stop`` (0: never).

    Args: sigma ``mi.Float`` per packed sample; values: a tuple of K ``mi.Float`` per
    packed sample (K may be 0: opacity and depth alone); distortion: also return each ray's
    distortion (Mip-NeRF 360's, defined below), True: in the samples' distances t and
    intervals delta, or (u, du) ``mi.Float`` per packed sample: in those coordinates (a
    contracted march's s, ``spacing.coordinates``). Differentiable in sigma and values.
    """
    if distortion is True:
        distortion = (samples.t, samples.delta)
    return dr.custom(_PackedAccumulate, sigma, tuple(values), samples.t, samples.delta, samples.offset,
                     samples.count, stop, distortion or None)


# Mip-NeRF 360's distortion of a ray's weights (Barron et al. 2022, eq. 15), with each
# sample the interval of width du_i around u_i (its distance t_i and interval delta_i in scene
# units; through a contracted grid, its march coordinate s and bin width ds, which stay
# finite where t runs to infinity, as mip-NeRF 360 measures it in normalised s):
#
#     L = sum_{i,j} w_i w_j |u_i - u_j| + 1/3 sum_i w_i^2 du_i
#
# small when the weight is concentrated in a few nearby samples (a sharp surface), large
# when it is spread along the ray (a haze, floaters). With the samples in order along the
# ray, sum_{i,j} = 2 sum_i w_i (u_i W_<i - sum_{j<i} w_j u_j): one pass, O(samples). Its
# gradient joins the compositing gradient above: v_i gains dL/dw_i, and S gains
# sum_i w_i dL/dw_i = 2 L (L is quadratic in the weights).


def composite_packed(sigma, rgb, samples, background, stop: float = 0.0) -> Composited:
    """Composite packed samples (``march.PackedSamples``) into per-ray colour, depth, opacity.

    Args: sigma ``mi.Float`` and rgb ``mi.Color3f`` per packed sample (differentiable);
    background ``mi.Color3f`` of width 1 or R; stop: transmittance below which a ray
    stops (0: never). ``weights`` of the result is None (they are not stored).
    """
    acc, depth, opacity = accumulate_packed(sigma, (rgb[0], rgb[1], rgb[2]), samples, stop)
    return Composited(rgb=mi.Color3f(*acc) + (1.0 - opacity) * background, depth=depth, opacity=opacity,
                      weights=None)
