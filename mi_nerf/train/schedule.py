"""The schedules of a training run over its budget, as functions of ``progress`` in [0, 1]
(the share of the budget spent: steps, or minutes): the learning rates, the pose penalty's
share, the distortion loss's weight, and the samples (and so rays) a step draws.

How many rays a step draws: ``batch`` for the classic field (the report's 1024). For the
hash field, whose samples per ray follow the occupancy grid (many while the grid is still
full, few once it is pruned), the step instead aims at a number of samples placed (as
Instant-NGP keeps its samples per step fixed): ``batch_samples`` at the start of the budget,
growing exponentially to ``batch_growth`` times that at its end: early steps are many and
cheap, late ones average more rays. The ray count follows the samples per ray of the step
before, rounded down to a power of two between ``MIN_RAYS`` and ``MAX_RAYS``, so that only a
few array sizes (and kernels) occur.
"""
from __future__ import annotations

import math

from .config import TrainConfig

MIN_RAYS, MAX_RAYS = 256, 16384


def distortion_weight(config: TrainConfig, progress: float) -> float:
    """The distortion loss's weight at ``progress`` in [0, 1] of the budget: 0 before
    ``distortion_from`` (applied from the start it cost PSNR on ship, from half-way nothing;
    the field still ends as sharp), ``distortion`` after."""
    return config.distortion if progress >= config.distortion_from else 0.0


def _exponential(start: float, ratio: float, progress: float) -> float:
    """start * ratio^progress, progress clamped to [0, 1]: the schedules over the budget."""
    return start * ratio ** min(max(progress, 0.0), 1.0)


def learning_rate(config: TrainConfig, progress: float) -> float:
    """The learning rate at ``progress`` in [0, 1] of the budget: lr * lr_end^progress."""
    return _exponential(config.lr, config.lr_end, progress)


def pose_learning_rate(config: TrainConfig, progress: float) -> float:
    """The pose corrections' learning rate at ``progress``: 0 before ``pose_from`` (the field
    first), then pose_lr * pose_lr_end^progress."""
    if progress < config.pose_from:
        return 0.0
    return _exponential(config.pose_lr, config.pose_lr_end, progress)


def pose_penalty_share(config: TrainConfig, progress: float) -> float:
    """The share of the pose penalty's weights at ``progress``: rising linearly from 0 where
    the poses start learning (``pose_from``) to 1 at the end of the budget. Early, while the
    field is a fog, a view's images pull on it weakly, and the full weights (whose pull does
    not fade with the error) held 5 degrees of error back; late, they hold back the drift."""
    return min(max((progress - config.pose_from) / (1.0 - config.pose_from), 0.0), 1.0)


def batch_samples(config: TrainConfig, progress: float) -> float:
    """Samples the step at ``progress`` in [0, 1] of the budget aims at:
    batch_samples * batch_growth^progress (with ``batch_samples``; a large batch late in the
    budget, as a learning rate decays, averages the gradient's noise)."""
    return _exponential(config.batch_samples, config.batch_growth, progress)


def rays_for(config: TrainConfig, samples_per_ray: float, progress: float) -> int:
    """Rays of the step at ``progress``: ``batch``, or a power of two giving about
    ``batch_samples(config, progress)`` samples at ``samples_per_ray``."""
    if config.batch_samples is None or not samples_per_ray > 0:
        return config.batch
    want = batch_samples(config, progress) / samples_per_ray
    return int(min(max(2 ** math.floor(math.log2(max(want, 1.0))), MIN_RAYS), MAX_RAYS))
