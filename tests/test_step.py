"""The training step: drawing rays, and what it passes to the render passes."""
from dataclasses import asdict

import numpy as np
import pytest

from conftest import TINY_HASH
from mi_nerf import train
from mi_nerf.train import step


def test_every_pixel_of_a_large_split_can_be_drawn():
    import drjit as dr
    import mitsuba as mi
    n, h, w = 100, 400, 400  # 16 M pixels, more than 2^23
    draws = 1 << 21
    rng = mi.PCG32(size=draws, initstate=mi.UInt64(dr.arange(mi.UInt32, draws)), initseq=mi.UInt64(5))
    pixel = np.array(step.draw_pixels(rng, n * h * w)).astype(np.int64)
    assert pixel.min() >= 0 and pixel.max() < n * h * w
    # Scaling a 23-bit float would give even indices only; the low bits must be uniform.
    low = np.bincount(pixel % 16, minlength=16)
    chi2 = ((low - draws / 16) ** 2 / (draws / 16)).sum()
    assert chi2 < 40  # 15 degrees of freedom: p < 1e-3 above 37.7
    per_image = np.bincount(pixel // (h * w), minlength=n)
    chi2 = ((per_image - draws / n) ** 2 / (draws / n)).sum()
    assert chi2 < 150  # 99 degrees of freedom: p < 1e-3 above 149
    # Pixels near the end of the range are reached too.
    assert np.any(pixel >= n * h * w - 64)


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
