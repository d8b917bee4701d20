"""Checkpoints: round trips, errors naming the file, atomic writes, old checkpoints."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import FEATURED_HASH, SMALL
from mi_nerf.train import checkpoint
from mi_nerf import fields


def test_checkpoint_round_trip(tmp_path, rng):
    f = fields.ClassicField(**SMALL, seed=3)
    path = tmp_path / "c.npz"
    checkpoint.save(path, f, step=12, info={"note": "x"})
    g, meta, grid = checkpoint.load(path)
    assert grid is None
    assert meta["step"] == 12 and meta["kind"] == "classic" and meta["info"] == {"note": "x"}
    assert g.config() == f.config()
    x = mi.Point3f(rng.uniform(-1, 1, (3, 50)).astype(np.float32))
    d = dr.normalize(mi.Vector3f(1, 2, 3))
    np.testing.assert_array_equal(np.array(f(x, d)[0]), np.array(g(x, d)[0]))
    np.testing.assert_array_equal(np.array(f(x, d)[1]), np.array(g(x, d)[1]))


def test_checkpoint_errors_name_the_file(tmp_path):
    f = fields.ClassicField(**SMALL)
    path = tmp_path / "c.npz"
    checkpoint.save(path, f)
    with pytest.raises(ValueError, match=r"c.npz holds a 'classic' field, not 'hash'"):
        checkpoint.load(path, kind="hash")
    truncated = tmp_path / "t.npz"
    truncated.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match=r"checkpoint .*t.npz is corrupt or truncated"):
        checkpoint.load(truncated)
    with pytest.raises(FileNotFoundError, match=r"checkpoint .*missing.npz does not exist"):
        checkpoint.load(tmp_path / "missing.npz")
    with pytest.raises(ValueError, match=r"checkpoint .* is a folder, not a checkpoint file"):
        checkpoint.load(tmp_path)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match=r"other.npz is not a mi-nerf checkpoint"):
        checkpoint.load(other)


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    f = fields.ClassicField(**SMALL)
    path = tmp_path / "c.npz"
    checkpoint.save(path, f, step=1)
    good = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")
    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError):
        checkpoint.save(path, f, step=2)
    assert path.read_bytes() == good
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]


def test_checkpoints_from_before_deferred_shading_load_as_per_sample(tmp_path):
    """A checkpoint written before the ``shading`` option existed has per-sample shading."""
    import json
    from mi_nerf.train import checkpoint
    f = fields.HashField(**FEATURED_HASH, shading="sample")
    checkpoint.save(tmp_path / "c.npz", f)
    meta, arrays = checkpoint.read(tmp_path / "c.npz")
    del meta["config"]["shading"]
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "old.npz", **arrays)
    g, _, _ = checkpoint.load(tmp_path / "old.npz")
    assert g.config()["shading"] == "sample" and g.shading == "sample"
    x = mi.Point3f(0.1, 0.2, 0.3)
    d = mi.Vector3f(0, 0, 1)
    np.testing.assert_array_equal(np.array(g(x, d)[1]), np.array(f(x, d)[1]))
