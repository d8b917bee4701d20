"""The schedules over a budget: learning rate, samples and rays per step."""
from dataclasses import asdict

import pytest

from conftest import TINY_HASH
from mi_nerf import data, train
from mi_nerf.train import schedule


def test_learning_rate_schedule():
    c = train.TrainConfig(field="hash", lr=1e-2, lr_end=0.05)
    assert schedule.learning_rate(c, 0.0) == pytest.approx(1e-2)
    assert schedule.learning_rate(c, 0.5) == pytest.approx(1e-2 * 0.05 ** 0.5)
    assert schedule.learning_rate(c, 1.0) == pytest.approx(5e-4)
    assert schedule.learning_rate(c, 3.0) == pytest.approx(5e-4)  # past the budget: stays at the end
    assert schedule.learning_rate(train.TrainConfig(field="classic"), 0.7) == 5e-4  # the report's constant rate


def test_batch_grows_over_the_budget(tiny_dataset, tmp_path):
    """Hash steps aim at 2^15 samples at the start of the budget and 8x that at its end
    (exponentially between; more over long --minutes budgets), as a power of two of rays;
    classic keeps the report's rays; a run saved before the setting existed resumes without
    growth; bad values are refused."""
    c = train.TrainConfig(field="hash")
    assert c.batch_growth == 8.0 and train.TrainConfig(field="classic").batch_growth == 1.0
    assert schedule.batch_samples(c, 0.0) == 2 ** 15
    assert schedule.batch_samples(c, 0.5) == pytest.approx(2 ** 15 * 8 ** 0.5)
    assert schedule.batch_samples(c, 1.0) == pytest.approx(2 ** 18)
    assert schedule.batch_samples(c, 3.0) == pytest.approx(2 ** 18)  # past the budget: stays at the end
    # 32 samples per ray: 1 024 rays, then 2^15 * 2.83 / 32 = 2 896 -> 2 048, then 8 192.
    assert [schedule.rays_for(c, 32.0, p) for p in (0.0, 0.5, 1.0)] == [1024, 2048, 8192]
    assert schedule.rays_for(train.TrainConfig(field="classic"), 10.0, 1.0) == 1024
    # Longer --minutes budgets grow more: 4x per minute, never less than 8x (mi-nerf bench's
    # budget is its schedule's); classic never grows; a saved run keeps its growth.
    growth = lambda **budget: train.TrainConfig(field="hash", **budget).batch_growth  # noqa: E731
    assert [growth(minutes=m) for m in (0.5, 2, 4, 10)] == [8.0, 8.0, 16.0, 40.0]
    assert growth(minutes=1, schedule_minutes=10) == 40.0
    assert train.TrainConfig(field="classic", minutes=10).batch_growth == 1.0
    saved = asdict(train.TrainConfig(field="hash", minutes=10))
    assert train.TrainConfig.from_dict({**saved, "minutes": 1.0}, "config.json").batch_growth == 40.0
    old = {k: v for k, v in asdict(c).items() if k != "batch_growth"}
    assert train.TrainConfig.from_dict(old, "config.json").batch_growth == 1.0
    # The step at the end of the budget draws the rays of the end.
    cfg = train.TrainConfig(field="hash", field_options=TINY_HASH, samples=32, grid_resolution=8,
                            batch_samples=512, batch_growth=4.0)
    trainer = train.Trainer(cfg, data.load_split(tiny_dataset, "train"), samples_per_ray=2.0)
    assert trainer.step(0, 1.0).rays == 1024
    with pytest.raises(ValueError, match="batch_growth must be positive"):
        train.train(tiny_dataset, tmp_path / "r", train.TrainConfig(batch_growth=0.0), progress=False)
    assert not (tmp_path / "r").exists()
