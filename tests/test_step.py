"""The training step: what it passes to the render passes."""
from dataclasses import asdict

import pytest

from conftest import TINY_HASH
from mi_nerf import train


def test_stop_transmittance_settings(tiny_dataset, tmp_path, monkeypatch):
    """Hash trains with gradients in front of T = 1e-2, classic (with a grid) of T = 1e-4; a
    run saved before the setting existed resumes with 1e-4; the step passes it to the
    pre-pass and to the loss's compositing; bad values are refused."""
    from mi_nerf import data
    from mi_nerf.render import volume
    assert train.TrainConfig(field="hash").stop_transmittance == 1e-2
    assert train.TrainConfig(field="classic").stop_transmittance == 1e-4
    old = {k: v for k, v in asdict(train.TrainConfig(field="hash")).items() if k != "stop_transmittance"}
    assert train.TrainConfig.from_dict(old, "config.json").stop_transmittance == 1e-4
    seen = []
    for name in ("marched_to_stop", "shade_packed"):
        real = getattr(volume, name)

        def spy(*args, _real=real, _name=name, **kwargs):
            seen.append((_name, kwargs.get("stop_transmittance", args[5] if _name == "shade_packed" else None)))
            return _real(*args, **kwargs)
        monkeypatch.setattr(volume, name, spy)
    cfg = train.TrainConfig(field="hash", field_options=TINY_HASH, samples=32, grid_resolution=8,
                            stop_transmittance=0.25)
    trainer = train.Trainer(cfg, data.load_split(tiny_dataset, "train"))
    trainer.step(0, 0.0)
    assert seen == [("marched_to_stop", 0.25), ("shade_packed", 0.25)]
    for bad in (-0.1, 1.0):
        with pytest.raises(ValueError, match="stop_transmittance must be in"):
            train.train(tiny_dataset, tmp_path / "r", train.TrainConfig(stop_transmittance=bad), progress=False)
    assert not (tmp_path / "r").exists()
