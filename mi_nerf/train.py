"""Training a field on posed images: random rays across all training views, Adam, MSE.

Each step draws ``batch`` pixels uniformly over every pixel of every training image,
jitters the ray inside its pixel (the ground truth integrates the pixel's area), renders
the rays through ``volume.render_rays`` with jittered stratified samples, and takes an
Adam step on the mean squared error (the report's SSD divided by 3 * batch, which only
rescales the gradient Adam normalises anyway). With an occupancy grid, training evaluates
all kept samples in one pass (no early termination): one field evaluation per step keeps
the number of distinct array sizes, and so of kernel compilations, small.

A run folder holds::

    config.json        the TrainConfig it was started with
    checkpoint.npz     the field, its occupancy grid and Adam's state (see ``checkpoint``),
                       written atomically
    train_log.csv      step, seconds, loss, psnr, rays/s, samples/s (field evaluations),
                       samples per ray, occupied fraction of the grid
    loss.png           loss against iterations (the report's "SSD vs iterations")

A folder that already holds a run is refused unless ``resume`` is set. A NaN or Inf loss
stops training with an error and leaves the last good checkpoint in place.
"""
from __future__ import annotations

import csv
import io
import json
import math
import time
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path

import drjit as dr
import mitsuba as mi
from tqdm import tqdm

from . import cameras, checkpoint, data, volume
from .field import make_field
from .images import atomic_write_text, save_figure
from .metrics import mse_to_psnr
from .occupancy import OccupancyGrid

LOG_COLUMNS = ("step", "seconds", "loss", "psnr", "rays_per_s", "samples_per_s", "samples_per_ray",
               "occupied")
DEFAULT_LR = {"classic": 5e-4, "hash": 1e-2}
# The hash field with its occupancy grid evaluates ~30 of 256 candidate samples per ray.
DEFAULT_SAMPLES = {"classic": 192, "hash": 256}


class TrainingDiverged(RuntimeError):
    pass


@dataclass
class TrainConfig:
    field: str = "hash"
    encoding: str = "frequency"
    field_options: dict = dc_field(default_factory=dict)  # extra keyword arguments of the field
    res: int | None = None           # train at this width (a divisor of the images'), None: as stored
    samples: int | None = None       # None: 192 for classic (the report's), 256 for hash
    batch: int = 1024
    lr: float | None = None          # None: 5e-4 for classic (the report's), 1e-2 for hash
    epochs: float | None = None      # passes over all training pixels
    iters: int | None = None
    minutes: float | None = None     # wall-clock budget of this invocation
    near: float = 2.0
    far: float = 6.0
    seed: int = 0
    checkpoint_every: int = 500
    background: tuple = (1.0, 1.0, 1.0)
    occupancy: bool | None = None    # skip empty space; None: on for hash, off for classic
    bound: float = 1.5               # the scene box [-bound, bound]^3 of the grid
    grid_resolution: int = 64
    grid_threshold: float = 1.0      # density below which a cell is empty (per unit)
    grid_every: int = 16             # steps between grid updates
    grid_warmup: int = 4             # steps before the first update (all cells occupied)

    def __post_init__(self):
        if self.samples is None:
            self.samples = DEFAULT_SAMPLES.get(self.field, 192)
        if self.lr is None:
            self.lr = DEFAULT_LR.get(self.field, 5e-4)
        if self.occupancy is None:
            self.occupancy = self.field == "hash"
        self.background = tuple(self.background)

    def check(self) -> None:
        for name in ("samples", "batch", "checkpoint_every", "grid_resolution", "grid_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1 (got {getattr(self, name)})")
        if not self.lr > 0:
            raise ValueError(f"--lr must be positive (got {self.lr})")
        if not (self.near >= 0 and self.far > self.near):
            raise ValueError(f"need 0 <= --near < --far (got {self.near}, {self.far})")
        for name in ("epochs", "iters", "minutes"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"--{name} must be positive (got {v})")

    def new_grid(self):
        if not self.occupancy:
            return None
        return OccupancyGrid(self.bound, self.grid_resolution, self.grid_threshold)

    def new_field(self):
        options = dict(self.field_options)
        if self.field == "classic":
            options.setdefault("encoding", self.encoding)
        options.setdefault("seed", self.seed)
        return make_field(self.field, **options)


class RayBatches:
    """Draws random training rays (and their target colours) from a split held in memory."""

    def __init__(self, split: data.Split, batch: int, seed: int = 0):
        self.n, self.h, self.w = split.images.shape[:3]
        self.batch, self.seed = batch, seed
        self.focal = split.focal
        self.pixels = self.n * self.h * self.w
        self.colors = mi.Float(split.images.reshape(-1))
        self.poses = cameras.flatten_poses(split.poses)

    def draw(self, step: int):
        """(origin, direction, target rgb) of ``batch`` rays for training step ``step``."""
        seed = dr.opaque(mi.UInt32, (step * 0x9E3779B1 + self.seed) & 0xFFFFFFFF)
        rng = mi.PCG32(size=self.batch, initstate=mi.UInt64(dr.arange(mi.UInt32, self.batch)),
                       initseq=mi.UInt64(seed))
        pixel = dr.minimum(mi.UInt32(rng.next_float32() * self.pixels), self.pixels - 1)
        image = pixel // (self.h * self.w)
        rest = pixel - image * (self.h * self.w)
        py, px = rest // self.w, rest % self.w
        pos = mi.Point2f(mi.Float(px) + rng.next_float32(), mi.Float(py) + rng.next_float32())
        o, d = cameras.rays(self.poses, self.focal, self.w, self.h, image, pos)
        target = dr.gather(mi.Color3f, self.colors, pixel)
        return o, d, target, seed


def read_log(run, upto: float = math.inf) -> list:
    """Rows (dicts of strings) of ``run/train_log.csv`` up to step ``upto``; [] without a log."""
    path = Path(run) / "train_log.csv"
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) <= upto]


def _write_log(path: Path, rows: list) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LOG_COLUMNS)
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def plot_loss(run: Path, rows: list) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    if not rows:
        return
    steps = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.2))
    ax[0].plot(steps, [float(r["loss"]) for r in rows], lw=0.8)
    ax[0].set(xlabel="iteration", ylabel="MSE loss", yscale="log", title="loss vs iterations")
    ax[1].plot(steps, [float(r["psnr"]) for r in rows], lw=0.8, color="C1")
    ax[1].set(xlabel="iteration", ylabel="training PSNR (dB)", title="PSNR vs iterations")
    save_figure(fig, run / "loss.png")


def train(data_dir, run_dir, config: TrainConfig | None = None, resume: bool = False,
          progress: bool = True, split: data.Split | None = None) -> dict:
    """Train (or resume) a run; returns a summary dict (steps, seconds, final loss/psnr)."""
    run = Path(run_dir)
    ckpt_path, config_path = run / "checkpoint.npz", run / "config.json"
    if resume:
        if not ckpt_path.exists():
            raise FileNotFoundError(f"cannot resume: {ckpt_path} does not exist")
        saved = TrainConfig(**json.loads(config_path.read_text()))
        if config is not None:  # only the stopping criteria may change on resume
            saved.iters, saved.epochs, saved.minutes = config.iters, config.epochs, config.minutes
        config = saved
    else:
        config = config or TrainConfig()
        if ckpt_path.exists() or config_path.exists():
            raise FileExistsError(f"{run} already holds a run; pass --resume to continue it, "
                                  "or choose another folder")
    config.check()
    if split is None:
        split = data.load_split(data_dir, "train", background=config.background, res=config.res)
    batches = RayBatches(split, config.batch, config.seed)

    opt = mi.ad.Adam(lr=config.lr)
    if resume:
        field, meta, grid = checkpoint.load(ckpt_path, kind=config.field, optimizer=opt)
        start_step = meta["step"]
        if config.occupancy and grid is None:
            grid = config.new_grid()
    else:
        field, grid, start_step = config.new_field(), config.new_grid(), 0
        checkpoint.attach(opt, field)
        run.mkdir(parents=True, exist_ok=True)
        atomic_write_text(config_path, json.dumps(asdict(config), indent=2))
    rows = read_log(run, start_step)
    background = mi.Color3f(config.background)

    limits = [math.inf]
    if config.iters:
        limits.append(config.iters)
    if config.epochs:
        limits.append(math.ceil(config.epochs * batches.pixels / config.batch))
    if len(limits) == 1 and not config.minutes:
        limits.append(math.ceil(3 * batches.pixels / config.batch))  # the report's 3 epochs
    last_step = min(limits)
    deadline = time.perf_counter() + 60.0 * config.minutes if config.minutes else math.inf

    elapsed = float(rows[-1]["seconds"]) if rows else 0.0
    step, loss_value = start_step, math.nan
    bar = tqdm(total=None if math.isinf(last_step) else last_step, initial=start_step,
               desc="training", unit="it", disable=not progress)
    while step < last_step and time.perf_counter() < deadline:
        t0 = time.perf_counter()
        field.set_params({k: opt[k] for k in field.params})
        if grid is not None and step >= config.grid_warmup and step % config.grid_every == 0:
            grid.update(field.density, seed=step)
        o, d, target, seed = batches.draw(step)
        out = volume.render_rays(field, o, d, config.near, config.far, config.samples, background,
                                 jitter_seed=seed, grid=grid, segments=1)
        loss = dr.mean(dr.square(out.rgb - target), axis=None)
        # Evaluate the forward pass first: traced together with the backward pass, its
        # values are recomputed inside each backward kernel (measured 4x slower).
        dr.eval(loss)
        # (A batch can miss every occupied cell; then there is no gradient this step.)
        dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
        loss_value = float(loss.numpy().reshape(-1)[0])
        if not math.isfinite(loss_value):
            bar.close()
            raise TrainingDiverged(f"loss became {loss_value} at step {step}; training stopped, "
                                   f"the last good checkpoint is {ckpt_path} (lower --lr?)")
        opt.step()
        dr.eval(*[opt[k] for k in field.params])
        step += 1
        dt = time.perf_counter() - t0
        elapsed += dt
        rays_s = config.batch / dt
        per_ray = out.evaluated / config.batch
        occupied = grid.occupied_fraction() if grid is not None and step % 16 == 0 else (
            float(rows[-1]["occupied"]) if rows else 1.0)
        row = dict(step=step, seconds=f"{elapsed:.3f}", loss=f"{loss_value:.6g}",
                   psnr=f"{mse_to_psnr(loss_value):.3f}", rays_per_s=f"{rays_s:.0f}",
                   samples_per_s=f"{out.evaluated / dt:.0f}", samples_per_ray=f"{per_ray:.1f}",
                   occupied=f"{occupied:.4f}")
        rows.append(row)
        bar.update(1)
        bar.set_postfix(loss=f"{loss_value:.4g}", psnr=f"{mse_to_psnr(loss_value):.2f}",
                        rays_s=f"{rays_s:.0f}", spr=f"{per_ray:.0f}", occ=f"{occupied:.3f}")
        if step % config.checkpoint_every == 0:
            _save(run, field, opt, step, rows, grid)
    bar.close()
    _save(run, field, opt, step, rows, grid)
    plot_loss(run, rows)
    return {"steps": step, "seconds": elapsed, "loss": loss_value,
            "psnr": mse_to_psnr(loss_value) if math.isfinite(loss_value) else math.nan,
            "checkpoint": str(ckpt_path), "params": field.n_params(),
            "param_bytes": 4 * field.n_params(),
            "samples_per_ray": float(rows[-1]["samples_per_ray"]) if rows else math.nan,
            "occupied": grid.occupied_fraction() if grid is not None else 1.0}


def _save(run: Path, field, opt, step: int, rows: list, grid) -> None:
    field.set_params({k: opt[k] for k in field.params})
    checkpoint.save(run / "checkpoint.npz", field, step=step, optimizer=opt, grid=grid)
    _write_log(run / "train_log.csv", rows)
