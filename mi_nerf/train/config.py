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
from dataclasses import MISSING, dataclass, field as dc_field, fields

import numpy as np

from ..errors import InputError
from ..fields import ENCODINGS, FIELDS, make_field
from ..data.frame import BOX, FAR, NEAR
from ..render.occupancy import DEFAULT_DECAY, DEFAULT_EMPTY_CHECK, OccupancyGrid
from ..render.volume import STOP_TRANSMITTANCE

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
        error_map=0.0,            # the report's uniform drawing
    ),
    "hash": dict(
        # Each value is the best of those raced side by side (the ablation in
        # docs/benchmarks.md turns each one back); the reason for each:
        samples=256,              # the march's step count: only samples in occupied cells exist
        lr=1e-2,
        lr_end=0.3,               # decayed exponentially over the budget; much further costs PSNR
        # A random colour per ray where images have alpha: over one fixed colour a haze in
        # empty space is free, and keeps empty cells of the grid occupied.
        random_background=True,
        occupancy=True,           # samples where the scene has content, not in empty space
        # Mip-NeRF 360's distortion loss per scene unit, from half-way through the budget
        # (``distortion_from``): level in PSNR, fewer samples per ray from then on (from the
        # start it cost PSNR).
        distortion=0.002,
        # Samples behind the point where a ray's transmittance falls below this get no
        # gradient: fewer evaluated with gradients, shorter steps (rendering still stops at
        # 1e-4).
        stop_transmittance=1e-2,
        # Samples a step places; the ray count follows the samples per ray (``schedule.rays_for``).
        batch_samples=1 << 15,
        # Samples per step grow over the budget to this times ``batch_samples``: a step costs
        # a fixed part whatever its size (Adam over every parameter, the table's gradient
        # buffers) plus a part per ray, so late steps average more rays for less. Over a
        # longer --minutes budget the growth is ``growth_per_minute`` per minute where that
        # is more.
        batch_growth=8.0,
        growth_per_minute=4.0,
        # The share of rays drawn by the error map (``errormap``), the rest uniformly: none, as
        # drawing by the error was level with uniform drawing at 2 and at 10 minutes.
        error_map=0.0,
    ),
}

# With --materials the lit field's normals come from the geometry (``render.normals``), which
# these settings sharpen (a thinner shell) and smooth where the photos show one colour
# (``train.smoothness``): each measured in docs/benchmarks.md (at a small cost in PSNR).
MATERIALS_DEFAULTS = dict(distortion=0.01, depth_smoothness=0.1)

# Settings of runs saved before they existed (resumed, such a run goes on as it was trained).
LEGACY_SETTINGS = {"distortion": 0.0, "distortion_from": 0.0, "depth_smoothness": 0.0, "stop_transmittance": 1e-4,
                   "batch_growth": 1.0, "contract": 0.0, "error_map": 0.0}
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


def default_words(setting) -> str | None:
    """The default of a ``TrainConfig`` field (a ``dataclasses.Field``) in words, for help
    texts; None where it has none (not given: no limit, or the data's)."""
    if setting.default is None and setting.name in FIELD_DEFAULTS["hash"]:
        return describe(setting.name)
    if setting.default is None or setting.default is MISSING:
        return None
    if isinstance(setting.default, tuple):
        return " ".join(map(str, setting.default))
    return setting.default if isinstance(setting.default, str) else _words(setting.default)


def help_text(setting) -> str:
    """The help of a ``TrainConfig`` field: its ``help``, with its default in words."""
    text, words = setting.metadata["help"], default_words(setting)
    if "{default}" in text:
        return text.replace("{default}", words)
    if words is None or "default" in text:
        return text
    return f"{text} (default: {words})" if text else f"(default: {words})"


# Words a setting's value may be besides a number (``parse_settings``).
WORDS = {"true": True, "false": False, "none": None}


def parse_value(text: str):
    """A setting's value from text: an int, else a float, else the text itself (field options
    such as ``levels=8``, ``shading=sample``)."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_settings(text: str) -> dict:
    """Comma-separated KEY=VALUE pairs (``scripts/race.py``'s configurations, ``scripts/
    bench_poses.py --set``) as a dict: true, false and none as Python's, the rest as
    ``parse_value`` reads it."""
    pairs = (pair.partition("=") for pair in filter(None, text.split(",")))
    return {key: WORDS[v.lower()] if v.lower() in WORDS else parse_value(v) for key, _, v in pairs}


def setting(default=None, help: str | None = None, parse: str | None = None, factory=None, **option):
    """A ``TrainConfig`` field with its documentation, from which ``mi-nerf train`` makes its
    option (``apps.cli``): ``help`` (a "{default}" in it is replaced by the default in words,
    ``default_words``; without it, "(default: ...)" is added where there is a default), and
    ``parse``, how the command line reads a value: int, float, positive_int, positive_float,
    flag (--x / --no-x), rgb, key_value, or None for a choice (``option["choices"]``). A field
    without ``help`` is no option."""
    metadata = dict(help=help, parse=parse, **option)
    if factory is not None:
        return dc_field(default_factory=factory, metadata=metadata)
    return dc_field(default=default, metadata=metadata)


@dataclass
class TrainConfig:
    """Everything a run is trained with. ``None`` means: the field's own default
    (``FIELD_DEFAULTS``); the other defaults are the same for every field. Each setting's
    ``help`` is its documentation (and ``mi-nerf train``'s help)."""
    field: str = setting("hash", "hash: hash grid + occupancy grid (fast on a CPU); classic: the report's 8x256 "
                         "MLP", choices=tuple(sorted(FIELDS)))
    encoding: str = setting("frequency", "input encoding of the classic field", choices=ENCODINGS)
    field_options: dict = setting(help="a field hyper-parameter, e.g. levels=8 or log2_table=17 (hash), width=128 "
                                  "(classic); extra keyword arguments of the field", parse="key_value",
                                  factory=dict, flag="--field-option", metavar="KEY=VALUE")
    res: int | None = setting(None, "train at this width (a whole divisor of the images'); default: as stored",
                              "positive_int")
    samples: int | None = setting(None, "bins per ray over [near, far]; with the grid, the march's steps, of "
                                  "which only those in occupied cells are sampled", "positive_int")
    batch: int = setting(1024, "rays per step (classic), rays of the first steps (hash)", "positive_int")
    batch_samples: int | None = setting(None, "samples per step; the ray count follows", "positive_int")
    batch_growth: float | None = setting(
        None, "samples per step at the end of the budget relative to --batch-samples, grown exponentially over "
        "it (default: {default}, or for hash %g per minute of a longer --minutes budget)"
        % FIELD_DEFAULTS["hash"]["growth_per_minute"], "positive_float")
    lr: float | None = setting(None, "Adam learning rate", "positive_float")
    lr_end: float | None = setting(None, "learning rate at the end of the budget relative to --lr, decayed "
                                   "exponentially", "positive_float")
    random_background: bool | None = setting(None, "train over a random colour per ray where images have alpha",
                                             "flag")
    distortion: float | None = setting(
        None, "weight of Mip-NeRF 360's distortion loss per ray, which concentrates each ray's weights (with the "
        "occupancy grid; default: {default}, or %g with --materials)" % MATERIALS_DEFAULTS["distortion"], "float")
    distortion_from: float = setting(0.5, "the fraction of the budget from which the distortion loss applies",
                                     "float")
    depth_smoothness: float | None = setting(
        None, "weight of an edge-aware depth smoothness prior on stencils of five pixels (with the occupancy grid, "
        "without the error map; default: %g with --materials, else 0)" % MATERIALS_DEFAULTS["depth_smoothness"],
        "float")
    stop_transmittance: float | None = setting(
        None, "with the grid, samples behind the point where a ray's transmittance falls below this get no "
        "gradient (default: {default}; rendering stops at %g)" % STOP_TRANSMITTANCE, "float")
    error_map: float | None = setting(
        None, "the share of training rays drawn in proportion to a running error per image tile (Instant-NGP's "
        "error map), each weighted so that the loss stays the mean over all pixels; the rest uniformly "
        "(default: {default})", "float")
    epochs: float | None = setting(None, "passes over all training pixels", "positive_float")
    iters: int | None = setting(None, "training steps (in all, counting those before --resume)", "positive_int")
    minutes: float | None = setting(None, "wall-clock budget of this invocation (with none of the three: 3 "
                                    "epochs, as in the report)", "positive_float")
    schedule_minutes: float | None = setting(
        None, "minutes of training the learning rate decays over (default: the run's time so far plus "
        "--minutes, or --iters steps)", "positive_float")
    near: float | None = setting(None, "start of the sampling range along rays, in the field's units (default: "
                                 "the dataset's near through its frame; 2 for NeRF-synthetic data)", "float")
    far: float | None = setting(None, "end of the sampling range (default: the dataset's; 6 for NeRF-synthetic)",
                                "float")
    seed: int = setting(0, "", "int")
    checkpoint_every: int = setting(500, "steps between checkpoints", "positive_int")
    background: tuple = setting((1.0, 1.0, 1.0), "RGB behind the object", "rgb")
    occupancy: bool | None = setting(None, "march through an occupancy grid", "flag")
    bound: float | None = setting(
        None, "half size of the box of the grid and the hash field, in the field's frame, where a dataset's "
        "aabb is [-1.5, 1.5]^3 (default: the dataset's: 1.5, or for a capture 1.5 times its aabb_scale, which "
        "reaches the room behind the object)", "positive_float")
    contract: float | None = setting(
        None, "contract space beyond the box [-R, R]^3 (field units) into a shell around it (mip-NeRF 360's scene "
        "contraction, for captures that reach the horizon; the hash field and the grid then span all of space, "
        "and samples beyond the box are spaced in disparity); 0: a bounded box (default: the data's: for a "
        "capture without Instant-NGP's aabb_scale, the box that holds the cameras; else off, as with --bound)",
        "float")
    grid_resolution: int = setting(64, "occupancy grid cells per axis", "positive_int")
    grid_threshold: float = 1.0      # density below which a cell is empty (per unit)
    grid_every: int = 16             # steps between grid updates
    grid_decay: float = DEFAULT_DECAY  # of the grid's density estimates, per update
    grid_empty_check: float = DEFAULT_EMPTY_CHECK  # fraction of empty cells an update re-checks
    grid_warmup: int = 4             # steps before the first update (all cells occupied)
    exposure: bool | None = setting(
        None, "learn a gain per training image and colour channel, for photos whose exposure and white balance "
        "vary (default: on for a capture, off for rendered data)", "flag")
    grid_carve: bool = setting(True, "before training, empty the grid cells that images with alpha show "
                               "background through (a visual hull; not where poses are refined: it trusts them)",
                               "flag")
    refine_poses: bool = setting(False, "learn a correction of every training view's pose with the field (for "
                                 "real poses, which are never exact); the refined poses are written into RUN",
                                 "flag")
    materials: bool = setting(False, "then learn the field's diffuse albedo under the light the dataset "
                              "recorded (its light.xml), for relighting with appearance=\"lit\"; takes the last "
                              "30%% of --minutes", "flag")
    pose_lr: float = setting(5e-3, "learning rate of the pose corrections, decayed to --pose-lr-end times it "
                             "over the budget", "positive_float")
    pose_lr_end: float = setting(0.01, "the pose corrections' learning rate at the end of the budget relative "
                                 "to --pose-lr (Adam's steps are ~lr even on pure noise)", "positive_float")
    pose_rotation_penalty: float = setting(
        1e-2, "weight of the views' mean turn (radians) in the loss, reached at the end of the budget (rising "
        "from 0 where the poses start)", "float")
    pose_translation_penalty: float = setting(
        1e-3, "weight of the views' mean translation (field units) in the loss, rising as the turn's", "float")
    pose_from: float = setting(0.1, "the fraction of the budget before the poses learn", "float")

    def __post_init__(self):
        if self.field not in FIELDS:
            raise InputError(f"field must be one of {', '.join(FIELDS)}, not {self.field!r}")
        defaults = FIELD_DEFAULTS[self.field]
        self._samples_given = self.samples is not None
        for name in ("samples", "lr", "lr_end", "random_background", "occupancy", "stop_transmittance",
                     "batch_samples", "error_map"):
            if getattr(self, name) is None:
                setattr(self, name, defaults[name])
        shaped = MATERIALS_DEFAULTS if self.materials and self.field == "hash" else {}
        if self.distortion is None:
            self.distortion = shaped.get("distortion", defaults["distortion"]) if self.occupancy else 0.0
        if self.depth_smoothness is None:
            self.depth_smoothness = shaped.get("depth_smoothness", 0.0) if self.stencils_drawn else 0.0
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
                               ("depth_smoothness", self.depth_smoothness >= 0, ">= 0"),
                               ("distortion_from", 0 <= self.distortion_from <= 1, "in [0, 1]"),
                               ("error_map", 0 <= self.error_map < 1, "in [0, 1)"),
                               ("bound", self.bound is None or self.bound > 0, "positive"),
                               ("contract", self.contract is None or self.contract >= 0, ">= 0"),
                               ("pose_lr", self.pose_lr > 0, "positive"),
                               ("pose_lr_end", 0 < self.pose_lr_end <= 1, "in (0, 1]"),
                               ("pose_from", 0 <= self.pose_from < 1, "in [0, 1)"),
                               ("pose_rotation_penalty", self.pose_rotation_penalty >= 0, ">= 0"),
                               ("pose_translation_penalty", self.pose_translation_penalty >= 0, ">= 0")):
            if not ok:
                raise InputError(f"{name} must be {rule} (got {getattr(self, name)})")
        if self.depth_smoothness and not self.stencils_drawn:
            raise InputError("depth_smoothness needs the occupancy grid and no error map (its stencils are drawn "
                             "uniformly)")
        if self.distortion and not self.occupancy:
            raise InputError("distortion needs the occupancy grid (its samples are composited ray by ray)")
        if self.contract and not (self.field == "hash" and self.occupancy):
            raise InputError("contract needs the hash field with the occupancy grid (--field hash --occupancy)")
        near, far = (NEAR if self.near is None else self.near), (FAR if self.far is None else self.far)
        if not (near >= 0 and far > near):
            raise InputError(f"need 0 <= near < far (got near={near}, far={far})")
        for name in ("epochs", "iters", "minutes", "schedule_minutes"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise InputError(f"{name} must be positive (got {v})")

    def take_range(self, split) -> None:
        """Fill an unset near/far, bound and contraction with ``split``'s (field units); with a
        sampling range longer than the standard one, more steps, for the same step length
        (unless ``samples`` was given).

        Contraction (``contract``, the inner half-size R): unset, the data's (``split.contract``)
        unless a ``bound`` was given or the field cannot be contracted; where on, the box of
        the field and the grid is [-R, R]^3."""
        standard = self.near is None and self.far is None
        self.near = split.near if self.near is None else self.near
        self.far = split.far if self.far is None else self.far
        if self.contract is None:
            contractible = self.bound is None and self.field == "hash" and self.occupancy
            self.contract = float(split.contract) if contractible else 0.0
        if self.contract:
            self.bound = self.contract
        self.bound = split.bound if self.bound is None else self.bound
        if standard and not self._samples_given and self.far - self.near > (FAR - NEAR) * (1.0 + 1e-6):
            self.samples = int(math.ceil(self.samples * (self.far - self.near) / (FAR - NEAR)))
            self._samples_given = True  # once

    def render_settings(self) -> dict:
        """How the trained field is rendered (stored in its checkpoint)."""
        return dict(samples=self.samples, near=self.near, far=self.far, background=list(self.background))

    @property
    def stencils_drawn(self) -> bool:
        """Whether the depth smoothness's stencils can be drawn: they are composited ray by ray
        (the occupancy grid) and drawn uniformly (no error map)."""
        return bool(self.occupancy and not self.error_map)

    @property
    def extent(self) -> float:
        """Half size of the cube the field's encoding and the grid span: the box's, or twice
        it where contracted (``fields.contraction``)."""
        return (self.bound or BOX) * (2.0 if self.contract else 1.0)

    def new_grid(self):
        if not self.occupancy:
            return None
        return OccupancyGrid(self.bound or BOX, self.grid_resolution, self.grid_threshold, self.grid_decay,
                             self.grid_empty_check, contract=bool(self.contract))

    def new_field(self, split=None):
        """A fresh field. For hash, the finest resolution of its encoding, unless given,
        is the one ``split``'s pixels resolve (``finest_resolution``), and is recorded in
        ``field_options`` (the run's config.json then says what it was trained with)."""
        if self.field == "hash" and split is not None and "max_resolution" not in self.field_options:
            self.field_options = {**self.field_options,
                                  "max_resolution": finest_resolution(split, self.extent)}
        options = dict(self.field_options)
        if self.field == "classic":
            options.setdefault("encoding", self.encoding)
        else:
            options.setdefault("bound", self.bound or BOX)  # the field's box is the grid's
            if self.contract:
                options.setdefault("contract", True)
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
    little (the ablation in docs/benchmarks.md)."""
    distance = float(np.median(np.linalg.norm(split.field_poses[:, :3, 3], axis=1)))
    cells = 2.0 * bound * split.focal / max(distance, 1e-6)
    return int(2 ** round(math.log2(min(max(cells, 16.0), 4096.0))))
