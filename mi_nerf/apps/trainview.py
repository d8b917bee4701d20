"""``mi-nerf train ... --view``: the live viewer (``viewer``) in the training process.

``TrainView`` is ``loop.train``'s callback. After a training step it renders what the page
has due (``Viewer.pump``), on the training thread itself: one thread owns every Mitsuba call,
so a training step and a frame never run at once, and no field is copied: the viewer's nerf
integrator renders the trainer's own field and occupancy grid as they learn.

The view's time is held to a ``share`` of the wall clock (the page's slider; ``--view-share``):
after a step, it renders only while the seconds its frames and tasks took stay under ``share``
of the seconds since training began, and the moving frames are sized for that share of the
measured render rate (``LiveView.share``). So with the default share of 0.15 training loses at
most about that part of its steps (measured by ``scripts/bench_trainview.py``). A camera at
rest gets a full frame of the newest field every ``REFRESH_S`` seconds. The page shows the
step, the loss, the training PSNR and the time left.

The mesh button exports the field as it is: the trainer saves it to a temporary checkpoint
first (in a folder of its own, removed with the view). When training ends (``finish``), the
view goes on from its own thread with the final field until the process stops.
"""
from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from ..train import loop
from ..train.metrics import mse_to_psnr
from .viewer import Viewer

REFRESH_S = 2.0   # a camera at rest: the newest field's full frame this often
STATUS_S = 0.5    # the page's training line this often
SHARE = 0.15      # the default share of the time the view may take


class TrainView:
    """The training callback of ``--view`` (the module's description)."""

    def __init__(self, data_dir, run_dir, port: int = 7007, share: float = SHARE, max_width: int = 512,
                 fps: float = 10.0, clock=time.perf_counter, split=None):
        self.data_dir, self.run, self.split = data_dir, Path(run_dir), split
        self.port, self.share, self.max_width, self.fps, self.clock = port, float(share), max_width, fps, clock
        self.viewer, self.trainer, self.saved = None, None, None
        self.budget_s = math.nan   # with --minutes: the field's seconds (``loop.field_budget``)
        self.began = self.view_s = 0.0
        self.refreshed = self.said = -math.inf
        self.steps_at_start, self.step = 0, 0

    @property
    def url(self) -> str:
        return f"http://localhost:{self.port}"

    def open(self, trainer) -> Viewer:
        """The viewer of ``trainer``'s field (its integrator built from a temporary checkpoint,
        then given the trainer's field and grid themselves)."""
        self.trainer, self.saved = trainer, tempfile.TemporaryDirectory(prefix="mi-nerf-view-")
        if trainer.config.minutes:
            self.budget_s = loop.field_budget(trainer.config, self.data_dir)
        first = Path(self.saved.name) / "view.npz"
        trainer.save(first, 0)
        data = self.split if self.split is not None else self.data_dir
        viewer = Viewer(first, data=data, port=self.port, max_width=self.max_width, fps=self.fps, out=self.run,
                        thread=False)
        field = viewer.field
        field.renderer.field, field.renderer.grid = trainer.field, trainer.grid
        viewer.checkpoint = self.checkpoint
        viewer.share = self.share
        slider = viewer.server.gui.add_slider("View share", 0.05, 0.9, 0.05, self.share)
        slider.on_update(lambda _: self.set_share(slider.value))
        self.training = viewer.server.gui.add_markdown("training: starting")
        self.viewer = viewer
        return viewer

    def set_share(self, share: float) -> None:
        self.share = self.viewer.share = float(share)
        self.viewer.refresh()

    def checkpoint(self) -> Path:
        """The field as it is now, saved for the mesh export (``Viewer.checkpoint``)."""
        path = Path(self.saved.name) / "view.npz"
        self.trainer.save(path, self.step)
        return path

    def __call__(self, step: int, trainer) -> None:
        now = self.clock()
        if self.viewer is None:
            self.open(trainer)
            self.began, self.steps_at_start = now, step - 1
            print(f"mi-nerf train: the view is at {self.url}", flush=True)
        self.step = step
        if now - self.said >= STATUS_S:
            self.said = now
            self.training.content = self.status(step, trainer, now)
        if now - self.refreshed >= REFRESH_S:
            self.refreshed = now
            self.viewer.refresh()
        while self.view_s < self.share * (now - self.began):
            t0 = self.clock()
            ran = self.viewer.pump()
            self.view_s += self.clock() - t0
            if not ran:
                break

    def status(self, step: int, trainer, now: float) -> str:
        """The page's training line: step, loss, PSNR and the time left."""
        config, result = trainer.config, trainer.last_result
        loss = "" if result is None else f" · loss {result.loss:.4g} · PSNR {mse_to_psnr(result.loss):.2f} dB"
        elapsed = now - self.began
        if config.minutes:
            left = self.budget_s - elapsed
        else:
            last = loop.last_step(config, trainer.batches.pixels)
            done = max(step - self.steps_at_start, 1)
            left = (last - step) * elapsed / done if math.isfinite(last) else math.nan
        left = max(left, 0.0)
        left_text = f" · {int(left // 60)}:{int(left % 60):02d} left" if math.isfinite(left) else ""
        return f"training: step {step}{loss}{left_text}"

    def finish(self) -> None:
        """Training ended: the view goes on from its own thread."""
        if self.viewer is not None:
            self.training.content = f"training done: step {self.step}"
            self.viewer.refresh()
            self.viewer.start()

    def stop(self) -> None:
        if self.viewer is not None:
            self.viewer.stop()
        if self.saved is not None:
            self.saved.cleanup()
