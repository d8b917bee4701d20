"""Training a field on posed images: its settings (``config``), the schedules over a budget
(``schedule``), the step (``step``), the run in a folder (``loop``, ``rundir``), what is learned
beside the field (``poses``, ``exposure``), the stored field (``checkpoint``) and the metrics.

The public entry points, re-exported here: ``train`` (a run), ``Trainer`` (the step),
``TrainConfig`` and ``load_config``.
"""
from .config import TrainConfig
from .loop import load_config, train
from .step import Trainer, TrainingDiverged

__all__ = ["TrainConfig", "Trainer", "TrainingDiverged", "load_config", "train"]
