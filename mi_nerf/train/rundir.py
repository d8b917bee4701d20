"""A training run's folder, the one place that names and parses its files::

    config.json        the training configuration it was started with (``config.TrainConfig``)
    checkpoint.npz     the field, its occupancy grid, Adam's state and how to render it
                       (``checkpoint``), written atomically
    train_log.csv      one row per step: step, seconds, loss, psnr, rays/s, samples/s (field
                       evaluations with gradients), samples per ray (the same), samples placed
                       per ray, occupied fraction of the grid, lr
    loss.png           loss and training PSNR against iterations
    metrics.json       the last evaluation (``evaluate``), eval_<split>/ its images
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from ..errors import InputError, MissingFileError
from ..data.images import atomic_write_text

LOG_COLUMNS = ("step", "seconds", "loss", "psnr", "rays_per_s", "samples_per_s", "samples_per_ray",
               "generated_per_ray", "occupied", "lr")


def config_path(run) -> Path:
    return Path(run) / "config.json"


def checkpoint_path(run) -> Path:
    return Path(run) / "checkpoint.npz"


def log_path(run) -> Path:
    return Path(run) / "train_log.csv"


def metrics_path(run) -> Path:
    return Path(run) / "metrics.json"


def holds_run(run) -> bool:
    return checkpoint_path(run).exists() or config_path(run).exists()


def read_config(run) -> dict:
    """The run's configuration as saved (a dict), with errors naming the file."""
    path = config_path(run)
    if not path.is_file():
        raise MissingFileError(f"{path} does not exist: {run} holds no training run")
    try:
        config = json.loads(path.read_text())
    except ValueError as e:
        raise InputError(f"{path} is not valid JSON: {e}") from None
    if not isinstance(config, dict):
        raise InputError(f"{path}: expected a JSON object")
    return config


def write_config(run, config: dict) -> None:
    atomic_write_text(config_path(run), json.dumps(config, indent=2))


def read_log(run, upto: float = math.inf) -> list:
    """Rows (dicts of strings) of the training log up to step ``upto``; [] without a log."""
    path = log_path(run)
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["step"]) <= upto]


def write_log(run, rows: list) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=LOG_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(log_path(run), buf.getvalue())
