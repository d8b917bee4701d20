"""The live view in training (``mi-nerf train --view``): the page shows the trainer's own field
as it learns (a frame equals the final checkpoint's render), the training line, and the view's
time held to its share of the clock."""
import types

import numpy as np
import pytest

from mi_nerf import data
from mi_nerf.apps import fieldview, trainview
from mi_nerf.apps.liveview import Camera
from mi_nerf.train import TrainConfig, train
from conftest import SMALL, StandInClient, free_port

FAST = dict(field="classic", field_options=SMALL, samples=24, batch=256, lr=5e-3, checkpoint_every=1000)


def test_the_view_shows_the_field_as_it_trains(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setattr(trainview, "STATUS_S", 0.0)   # the page's line after every step
    monkeypatch.setattr(trainview, "REFRESH_S", 0.0)  # and the newest field's frame, within the share
    split = data.load_split(tiny_dataset, "train")
    view = trainview.TrainView(tiny_dataset, tmp_path / "run", port=free_port(), share=0.5, max_width=32,
                               split=split)
    client, lines = StandInClient(), []

    def callback(step, trainer):
        view(step, trainer)
        if step == 1:
            view.viewer._connect(client)
        lines.append(view.training.content)

    try:
        (tmp_path / "run").mkdir()
        train(tiny_dataset, tmp_path / "run", TrainConfig(iters=40, **FAST), split=split, progress=False,
              callback=callback)
        assert len(client.frames) >= 2 and "step 40 · loss" in lines[-1] and "left" in lines[-1], lines[-1]
        assert np.abs(client.frames[-1].astype(float) - client.frames[0]).mean() > 1.0   # the field learned
        assert sorted(p.name for p in (tmp_path / "run").iterdir() if p.name.startswith(".")) == []
        # The view's integrator renders the trainer's field itself: after training, the
        # same frame as the final checkpoint's.
        camera = Camera.of(split.poses[1], 0.7, 1.0)
        live = view.viewer.field.render(camera, 24, 24)
        saved = fieldview.FieldView(tmp_path / "run", split.poses[1]).render(camera, 24, 24)
        np.testing.assert_allclose(live, saved, atol=1e-4)
        assert live.std() > 0.01
        exported = fieldview.FieldView(view.viewer.checkpoint(), split.poses[1])   # what the mesh button exports
        np.testing.assert_allclose(exported.render(camera, 24, 24), live, atol=1e-4)
    finally:
        view.stop()


class Clocked:
    """A stand-in viewer whose frames take ``frame`` seconds on a stand-in clock."""

    def __init__(self, clock, frame):
        self.clock, self.frame, self.frames = clock, frame, 0

    def pump(self):
        self.clock.now += self.frame
        self.frames += 1
        return True

    def refresh(self):
        pass


@pytest.mark.parametrize("share, frame", [(0.15, 0.01), (0.15, 0.2), (0.5, 0.05)])
def test_the_views_time_is_held_to_its_share(share, frame):
    """Steps of 40 ms, frames of 10-200 ms: after 60 s, the frames took the share of the clock,
    give or take one frame."""
    clock = types.SimpleNamespace(now=0.0)
    view = trainview.TrainView(".", ".", share=share, clock=lambda: clock.now)
    view.viewer, view.training = Clocked(clock, frame), types.SimpleNamespace(content="")
    view.status = lambda *a: ""
    view(1, None)
    view.began = 0.0
    step = 1
    while clock.now < 60.0:
        clock.now += 0.04
        step += 1
        view(step, None)
    assert abs(view.view_s - share * clock.now) <= frame + 1e-9
    assert view.viewer.frames == round(view.view_s / frame)
