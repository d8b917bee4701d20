"""A training run in a run folder (``rundir``): ``Trainer`` steps under a budget, with
checkpoints, a log (train_log.csv), a loss plot and, for refined poses, the refined
transforms file.

The budget is --iters (or --epochs) steps, or --minutes of training; the schedules run over
the whole budget (``schedule``), so that a run resumed with the minutes it has left continues
where it stopped. What a run is trained with, and each field's defaults, is
``config.TrainConfig``. A folder that already holds a run is refused unless ``resume`` is
set. A NaN or Inf loss stops training with an error and leaves the last good checkpoint in
place.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict
from pathlib import Path

from . import materials, rundir
from .config import TrainConfig
from .metrics import mse_to_psnr
from .step import StepResult, Trainer, TrainingDiverged
from .. import data
from ..data.images import save_figure
from ..errors import ExistsError, InputError, MissingFileError
from ..progress import bar as progress_bar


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


def load_config(run) -> TrainConfig:
    """The configuration a run folder was started with."""
    return TrainConfig.from_dict(rundir.read_config(run), rundir.config_path(run))


def train(data_dir, run_dir, config: TrainConfig | None = None, resume: bool = False,
          progress: bool = True, split: data.Split | None = None, callback=None) -> dict:
    """Train (or resume) a run; returns a summary dict (steps, seconds, final loss/psnr).

    On resume, the run's saved configuration is used, with the stopping criteria (iters,
    epochs, minutes) of ``config``. ``callback(step, trainer)``, where given, runs after
    every step (a benchmark's probe; its time counts against --minutes). With refined
    poses, the run holds them as a transforms file of the data's own name and layout
    (``data.write_poses``).
    """
    run = Path(run_dir)
    ckpt_path = rundir.checkpoint_path(run)
    config = _run_config(run, config, resume)
    budget_s = field_budget(config, data_dir)
    if split is None:
        split = data.load_split(data_dir, "train", background=config.background, res=config.res)
    trainer, start_step, rows = _start(run, config, split, resume)
    final_step = last_step(config, trainer.batches.pixels)
    if resume and start_step >= final_step:
        raise InputError(f"{run} has trained {start_step} steps already: --iters {config.iters} leaves nothing "
                         "to do (give more steps, or --minutes)")
    deadline = time.perf_counter() + budget_s if config.minutes else math.inf

    elapsed = float(rows[-1]["seconds"]) if rows else 0.0
    horizon_s = _horizon(config, elapsed, budget_s)
    step, loss_value = start_step, math.nan
    grid = trainer.grid
    bar = progress_bar(total=None if math.isinf(final_step) else final_step, initial=start_step,
                       desc="training", unit="it", disable=not progress)
    while step < final_step and time.perf_counter() < deadline:
        t0 = time.perf_counter()
        try:
            r = trainer.step(step, max(step / final_step, elapsed / horizon_s))
        except TrainingDiverged as e:
            bar.close()
            raise TrainingDiverged(f"{e}; training stopped, the last good checkpoint is {ckpt_path} "
                                   "(lower --lr?)") from None
        loss_value = r.loss
        step += 1
        dt = time.perf_counter() - t0
        elapsed += dt
        occupied = grid.occupied_fraction() if grid is not None and step % 16 == 0 else (
            float(rows[-1]["occupied"]) if rows else 1.0)
        rows.append(_log_row(step, elapsed, dt, r, occupied))
        bar.update(1)
        bar.set_postfix(loss=f"{loss_value:.4g}", psnr=f"{mse_to_psnr(loss_value):.2f}", rays=r.rays,
                        rays_s=f"{r.rays / dt:.0f}", spr=f"{r.evaluated / r.rays:.0f}", occ=f"{occupied:.3f}",
                        refresh=False)
        if callback is not None:
            callback(step, trainer)
        if step % config.checkpoint_every == 0:
            _save(run, trainer, step, rows, split)
    bar.close()
    _save(run, trainer, step, rows, split)
    plot_loss(run, rows)
    fitted = None
    if config.materials:  # the materials' share of the budget (a minute under a budget of steps)
        seconds = 60.0 * config.minutes * materials.SHARE if config.minutes else 60.0
        fitted = materials.fit(ckpt_path, data_dir, split, seconds, config.seed, progress)
    return _summary(step, elapsed, loss_value, ckpt_path, trainer, rows, fitted)


def _summary(step: int, elapsed: float, loss_value: float, ckpt_path, trainer, rows: list, fitted) -> dict:
    """What ``train`` returns."""
    grid = trainer.grid
    return {"materials": fitted, "steps": step, "seconds": elapsed, "loss": loss_value,
            "psnr": mse_to_psnr(loss_value) if math.isfinite(loss_value) else math.nan,
            "checkpoint": str(ckpt_path), "params": trainer.field.n_params(),
            "param_bytes": 4 * trainer.field.n_params(),
            "samples_per_ray": float(rows[-1]["samples_per_ray"]) if rows else math.nan,
            "occupied": grid.occupied_fraction() if grid is not None else 1.0}


def field_budget(config: TrainConfig, data_dir) -> float:
    """Seconds of --minutes the field trains for: all of them, or with --materials all but the
    materials' share (``materials.SHARE``; a recorded light Mitsuba cannot load is refused
    first, before anything is written)."""
    if config.materials:
        materials.light_of(data_dir)
    return 60.0 * (config.minutes or 0.0) * (1.0 - materials.SHARE if config.materials else 1.0)


def _horizon(config: TrainConfig, elapsed: float, budget_s: float) -> float:
    """Seconds of training the schedules run over, for a run that has trained ``elapsed``:
    the whole budget, so that a run resumed with the minutes it has left (or with the same
    --iters) continues where it stopped; inf for a budget of steps."""
    if config.schedule_minutes:  # a budget spread over several invocations (mi-nerf bench)
        return 60.0 * config.schedule_minutes
    return elapsed + budget_s if config.minutes else math.inf


def _start(run: Path, config: TrainConfig, split: data.Split, resume: bool) -> tuple:
    """(the ``Trainer``, its first step, the log's rows before it): the saved run's where
    ``resume``, else a new one's (its folder made, its config.json written)."""
    if not resume:
        trainer = Trainer(config, split)
        run.mkdir(parents=True, exist_ok=True)
        rundir.write_config(run, asdict(config))
        return trainer, 0, []
    trainer, start_step = Trainer.resume(config, split, rundir.checkpoint_path(run))
    rows = rundir.read_log(run, start_step)
    trainer.samples_per_ray = float(rows[-1].get("generated_per_ray") or math.nan) if rows else math.nan
    return trainer, start_step, rows


def _run_config(run: Path, config: TrainConfig | None, resume: bool) -> TrainConfig:
    """The configuration to train ``run`` with, checked: the saved one with ``config``'s
    stopping criteria (resume), or ``config`` for a folder that holds no run yet."""
    if resume:
        if not rundir.checkpoint_path(run).exists():
            raise MissingFileError(f"cannot resume: {rundir.checkpoint_path(run)} does not exist")
        saved = load_config(run)
        if config is not None:
            saved.iters, saved.epochs, saved.minutes = config.iters, config.epochs, config.minutes
        config = saved
    else:
        config = config or TrainConfig()
        if rundir.holds_run(run):
            raise ExistsError(f"{run} already holds a run; pass --resume to continue it, "
                              "or choose another folder")
    config.check()
    return config


def last_step(config: TrainConfig, pixels: int) -> float:
    """The step count the budget allows: --iters, --epochs over ``pixels`` training pixels,
    the report's 3 epochs when no budget is given, inf under --minutes alone."""
    limits = [math.inf]
    if config.iters:
        limits.append(config.iters)
    if config.epochs:
        limits.append(math.ceil(config.epochs * pixels / config.batch))
    if len(limits) == 1 and not config.minutes:
        limits.append(math.ceil(3 * pixels / config.batch))  # the report's 3 epochs
    return min(limits)


def _log_row(step: int, elapsed: float, dt: float, r: StepResult, occupied: float) -> dict:
    """The train_log.csv row of a step that took ``dt`` seconds, ``elapsed`` in all."""
    return dict(step=step, seconds=f"{elapsed:.3f}", loss=f"{r.loss:.6g}", psnr=f"{mse_to_psnr(r.loss):.3f}",
                rays_per_s=f"{r.rays / dt:.0f}", samples_per_s=f"{r.evaluated / dt:.0f}",
                samples_per_ray=f"{r.evaluated / r.rays:.1f}",
                generated_per_ray=repr(r.generated / r.rays),  # exact: sizes the next step
                occupied=f"{occupied:.4f}", lr=f"{r.lr:.4g}")


def _save(run: Path, trainer: Trainer, step: int, rows: list, split: data.Split) -> None:
    trainer.save(rundir.checkpoint_path(run), step)
    if trainer.refine and split.source is not None:
        data.write_poses(split, trainer.world_poses(), run / split.source.name)
    rundir.write_log(run, rows)
