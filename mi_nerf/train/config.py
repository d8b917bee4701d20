"""What a run is trained with: ``TrainConfig``, and the defaults of each field, defined once.

``FIELD_DEFAULTS`` holds a concrete configuration per field, selected by the field's name:
``classic`` is the report's (192 bins, Adam at 5e-4, 1 024 rays a step, no grid), ``hash`` the
measured defaults of the hash field (docs/benchmarks.md has the ablation behind each value).
A ``TrainConfig`` setting left at None takes its field's value; the command line's help reads
the same table (``describe``). ``LEGACY_SETTINGS`` and ``LEGACY_OPTIONS`` are what runs and
checkpoints saved before a setting existed were trained with.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field as dc_field, fields

import numpy as np

from ..errors import InputError
from ..fields import FIELDS, make_field
from ..data.frame import BOX, FAR, NEAR
from ..render.occupancy import DEFAULT_DECAY, DEFAULT_EMPTY_CHECK, OccupancyGrid

FIELD_DEFAULTS = {
    "classic": dict(
        samples=192,              # the report's stratified bins over [near, far]
        lr=5e-4,                  # the report's Adam
        lr_end=1.0,               # a constant learning rate
        random_background=False,  # the report's white background
        occupancy=False,          # every bin evaluated
        distortion=0.0,           # the report's loss alone
        stop_transmittance=1e-4,  # (with a grid) gradients to where rendering stops
        batch_samples=None,       # fixed rays per step: ``batch`` (the report's 1 024)
        batch_growth=1.0,
        growth_per_minute=0.0,
    ),
    "hash": dict(
        # The step count of the grid march: only the samples in occupied cells exist
        # (128 cost 0.27 dB at 2 minutes).
        samples=256,
        lr=1e-2,
        # Decayed exponentially to 0.3 lr over the budget (level with constant at 2 and 10
        # minutes; 0.05 cost 1.3 dB).
        lr_end=0.3,
        # A random colour per ray where images have alpha: over one fixed colour a haze in
        # empty space is free, and keeps empty cells of the grid occupied (white: -0.5 dB).
        random_background=True,
        occupancy=True,           # without the grid: -3.3 dB at 2 minutes
        # Mip-NeRF 360's distortion loss per scene unit, from half-way through the budget
        # (``distortion_from``): level in PSNR, ~25% fewer samples per ray from then on; from
        # the start 0.002 cost ship 0.3 dB and 0.005 0.8 dB.
        distortion=0.002,
        # Samples behind the point where a ray's transmittance falls below this get no
        # gradient: ~28% fewer evaluated with gradients than at 1e-4, for ~19% shorter steps
        # (rendering still stops at 1e-4).
        stop_transmittance=1e-2,
        # Samples a step places; the ray count follows the samples per ray (``train.rays_for``).
        batch_samples=1 << 15,
        # Samples per step grow over the budget to this times ``batch_samples``: a step costs
        # ~11 ms whatever its size (Adam over 2.3 M parameters, the table's gradient buffers)
        # plus ~11 ms per 1 024 rays, so late steps average more rays for less. Over a longer
        # --minutes budget the growth is ``growth_per_minute`` per minute where that is more
        # (16x over the demo's 4 minutes, 40x over 10, which beat 8x by 0.18 dB side by side).
        batch_growth=8.0,
        growth_per_minute=4.0,
    ),
}

# Settings of runs saved before they existed (resumed, such a run goes on as it was trained).
LEGACY_SETTINGS = {"distortion": 0.0, "distortion_from": 0.0, "stop_transmittance": 1e-4, "batch_growth": 1.0}
# Field options of checkpoints written before they existed.
LEGACY_OPTIONS = {"hash": {"shading": "sample"}}


def default_growth(field: str, minutes: float | None) -> float:
    """The default ``batch_growth`` of ``field`` for a budget of ``minutes`` (None: of steps):
    its ``batch_growth``, or ``growth_per_minute`` per minute where that is more."""
    d = FIELD_DEFAULTS[field]
    return max(d["batch_growth"], d["growth_per_minute"] * (minutes or 0.0))


def describe(name: str) -> str:
    """The fields' defaults of setting ``name`` in words, for help texts: '192 for classic,
    256 for hash'."""
    return ", ".join(f"{_words(FIELD_DEFAULTS[f][name])} for {f}" for f in FIELDS)


def _words(value) -> str:
    if value is None:
        return "off"
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float) and 0 < abs(value) < 1e-3:  # 5e-4, not 0.0005
        mantissa, exponent = f"{value:e}".split("e")
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    return f"{value:g}"


@dataclass
class TrainConfig:
    """Everything a run is trained with. ``None`` means: the field's own default
    (``FIELD_DEFAULTS``); the other defaults are the same for every field."""
    field: str = "hash"
    encoding: str = "frequency"
    field_options: dict = dc_field(default_factory=dict)  # extra keyword arguments of the field
    res: int | None = None           # train at this width (a divisor of the images'), None: as stored
    samples: int | None = None       # bins per ray over [near, far]
    batch: int = 1024                # rays per step (without batch_samples), rays of the first step
    batch_samples: int | None = None  # samples placed per step (the ray count follows)
    batch_growth: float | None = None  # samples per step at the end of the budget / at the start
    lr: float | None = None          # Adam's learning rate
    lr_end: float | None = None      # lr at the end of the budget / lr (exponential decay)
    random_background: bool | None = None  # train over random colours where images have alpha
    distortion: float | None = None  # weight of Mip-NeRF 360's distortion loss per ray (with a grid)
    distortion_from: float = 0.5     # the fraction of the budget from which it applies
    stop_transmittance: float | None = None  # (with a grid) no gradient behind this transmittance
    epochs: float | None = None      # passes over all training pixels
    iters: int | None = None
    minutes: float | None = None     # wall-clock budget of this invocation
    schedule_minutes: float | None = None  # minutes of training the lr decays over; None: the
                                     # run's time so far + --minutes (or --iters steps)
    near: float | None = None        # the sampling range along rays, field units; None:
    far: float | None = None         # the dataset's (its near/far through its frame; 2 and 6)
    seed: int = 0
    checkpoint_every: int = 500
    background: tuple = (1.0, 1.0, 1.0)
    occupancy: bool | None = None    # march through an occupancy grid
    bound: float | None = None       # the box [-bound, bound]^3 of the grid and the hash field,
                                     # field units; None: the dataset's (1.5, or a capture's
                                     # box that reaches its background)
    grid_resolution: int = 64
    grid_threshold: float = 1.0      # density below which a cell is empty (per unit)
    grid_every: int = 16             # steps between grid updates
    grid_decay: float = DEFAULT_DECAY  # of the grid's density estimates, per update
    grid_empty_check: float = DEFAULT_EMPTY_CHECK  # fraction of empty cells an update re-checks
    grid_warmup: int = 4             # steps before the first update (all cells occupied)
    exposure: bool | None = None     # learn a gain per training image (None: for captures)
    grid_carve: bool = True          # empty the cells that images with alpha show background
                                     # through, before training (a visual hull; not where
                                     # poses are refined: it trusts them)
    refine_poses: bool = False       # learn a pose correction per training view (``poses``)
    pose_lr: float = 5e-3            # Adam's learning rate of the corrections
    pose_lr_end: float = 0.01        # their lr at the end of the budget / pose_lr (exponential decay:
                                     # Adam's steps are ~lr even on pure noise)
    pose_from: float = 0.1           # the fraction of the budget before the poses learn
    pose_rotation_penalty: float = 1e-2     # weight of mean |omega| (radians), at the end of the
    pose_translation_penalty: float = 1e-3  # budget; of mean |tau| (field units). Both rise from 0
                                            # where the poses start (``train.pose_penalty_share``)

    def __post_init__(self):
        if self.field not in FIELDS:
            raise InputError(f"field must be one of {', '.join(FIELDS)}, not {self.field!r}")
        defaults = FIELD_DEFAULTS[self.field]
        self._samples_given = self.samples is not None
        for name in ("samples", "lr", "lr_end", "random_background", "occupancy", "stop_transmittance",
                     "batch_samples"):
            if getattr(self, name) is None:
                setattr(self, name, defaults[name])
        if self.distortion is None:
            self.distortion = defaults["distortion"] if self.occupancy else 0.0
        if self.batch_growth is None:
            self.batch_growth = default_growth(self.field, self.schedule_minutes or self.minutes)
        self.background = tuple(self.background)

    @classmethod
    def from_dict(cls, values: dict, source) -> "TrainConfig":
        """A configuration from saved values, with errors naming ``source``."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(f"{source}: unknown training setting(s) {', '.join(unknown)}")
        return cls(**{**LEGACY_SETTINGS, **values})

    def check(self) -> None:
        for name in ("samples", "batch", "checkpoint_every", "grid_resolution", "grid_every"):
            if getattr(self, name) < 1:
                raise InputError(f"{name} must be at least 1 (got {getattr(self, name)})")
        if self.batch_samples is not None and self.batch_samples < 1:
            raise InputError(f"batch_samples must be at least 1 (got {self.batch_samples})")
        for name, ok, rule in (("lr", self.lr > 0, "positive"), ("batch_growth", self.batch_growth > 0, "positive"),
                               ("stop_transmittance", 0 <= self.stop_transmittance < 1, "in [0, 1)"),
                               ("lr_end", 0 < self.lr_end <= 1, "in (0, 1]"), ("distortion", self.distortion >= 0, ">= 0"),
                               ("distortion_from", 0 <= self.distortion_from <= 1, "in [0, 1]"),
                               ("bound", self.bound is None or self.bound > 0, "positive"),
                               ("pose_lr", self.pose_lr > 0, "positive"),
                               ("pose_lr_end", 0 < self.pose_lr_end <= 1, "in (0, 1]"),
                               ("pose_from", 0 <= self.pose_from < 1, "in [0, 1)"),
                               ("pose_rotation_penalty", self.pose_rotation_penalty >= 0, ">= 0"),
                               ("pose_translation_penalty", self.pose_translation_penalty >= 0, ">= 0")):
            if not ok:
                raise InputError(f"{name} must be {rule} (got {getattr(self, name)})")
        if self.distortion and not self.occupancy:
            raise InputError("distortion needs the occupancy grid (its samples are composited ray by ray)")
        near, far = (NEAR if self.near is None else self.near), (FAR if self.far is None else self.far)
        if not (near >= 0 and far > near):
            raise InputError(f"need 0 <= near < far (got near={near}, far={far})")
        for name in ("epochs", "iters", "minutes", "schedule_minutes"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise InputError(f"{name} must be positive (got {v})")

    def take_range(self, split) -> None:
        """Fill an unset near/far and bound with ``split``'s (field units); with a sampling
        range longer than the standard one, more steps, for the same step length (unless
        ``samples`` was given)."""
        standard = self.near is None and self.far is None
        self.near = split.near if self.near is None else self.near
        self.far = split.far if self.far is None else self.far
        self.bound = split.bound if self.bound is None else self.bound
        if standard and not self._samples_given and self.far - self.near > (FAR - NEAR) * (1.0 + 1e-6):
            self.samples = int(math.ceil(self.samples * (self.far - self.near) / (FAR - NEAR)))
            self._samples_given = True  # once

    def render_settings(self) -> dict:
        """How the trained field is rendered (stored in its checkpoint)."""
        return dict(samples=self.samples, near=self.near, far=self.far, background=list(self.background))

    def new_grid(self):
        if not self.occupancy:
            return None
        return OccupancyGrid(self.bound or BOX, self.grid_resolution, self.grid_threshold, self.grid_decay,
                             self.grid_empty_check)

    def new_field(self, split=None):
        """A fresh field. For hash, the finest resolution of its encoding, unless given,
        is the one ``split``'s pixels resolve (``finest_resolution``), and is recorded in
        ``field_options`` (the run's config.json then says what it was trained with)."""
        if self.field == "hash" and split is not None and "max_resolution" not in self.field_options:
            self.field_options = {**self.field_options,
                                  "max_resolution": finest_resolution(split, self.bound or BOX)}
        options = dict(self.field_options)
        if self.field == "classic":
            options.setdefault("encoding", self.encoding)
        else:
            options.setdefault("bound", self.bound or BOX)  # the field's box is the grid's
        options.setdefault("seed", self.seed)
        try:
            return make_field(self.field, **options)
        except TypeError as e:  # an unknown field option
            raise InputError(f"field option: {e}") from None


def finest_resolution(split, bound: float) -> int:
    """Grid cells per axis of the box [-bound, bound]^3 whose size is the footprint of a
    training pixel at the box centre (the cameras' median distance to it / the focal length
    in pixels), rounded to the nearest power of two: 512 for the 100 views of lego at
    400x400 (417), 1024 at 800x800, 256 at 200x200.

    Finer levels than the pixels resolve cost gathers, scatters and Adam traffic and teach
    little: on lego at 400x400, 16 levels up to 512 against 1024 were even at equal steps,
    and 12 levels up to 512 made steps 17% shorter at equal PSNR (docs/benchmarks.md)."""
    distance = float(np.median(np.linalg.norm(split.field_poses[:, :3, 3], axis=1)))
    cells = 2.0 * bound * split.focal / max(distance, 1e-6)
    return int(2 ** round(math.log2(min(max(cells, 16.0), 4096.0))))
