"""The classic field: architecture, gradients against finite differences, checkpoints."""
import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from conftest import SMALL
from mi_nerf import checkpoint, field, volume


def test_report_architecture_parameter_count():
    f = field.ClassicField()
    # 63 -> 256, 4 x (256 -> 256), (256 + 63) -> 256, 2 x (256 -> 256), 256 -> 1 + 256,
    # (256 + 27) -> 128, 128 -> 3: weights plus biases.
    expected = (63 * 256 + 256) + 4 * (256 * 256 + 256) + (319 * 256 + 256) + 2 * (256 * 256 + 256) \
        + (256 * 257 + 257) + (283 * 128 + 128) + (128 * 3 + 3)
    assert f.n_params() == expected
    assert f.params["layer5.weight_input"].shape == (256, 63)
    none = field.ClassicField(encoding="none")
    assert none.params["layer0.weight"].shape == (256, 3)
    assert none.params["view.weight_dir"].shape == (128, 3)


def test_outputs_are_valid(rng):
    f = field.ClassicField(**SMALL)
    x = mi.Point3f(rng.uniform(-1.5, 1.5, (3, 100)).astype(np.float32))
    d = dr.normalize(mi.Vector3f(rng.normal(size=(3, 100)).astype(np.float32)))
    sigma, rgb = f(x, d)
    assert dr.width(sigma) == 100 and np.all(np.array(sigma) >= 0)
    c = np.array(rgb)
    assert np.all((c > 0) & (c < 1))


def _render_loss(f, o, d, weights):
    out = volume.render_rays(f, o, d, 2.0, 6.0, 16, mi.Color3f(1.0))
    return dr.sum(dr.dot(out.rgb, weights) + 0.3 * out.opacity + 0.01 * out.depth)


@pytest.mark.parametrize("encoding", ["frequency", "none"])
def test_gradients_match_finite_differences(rng, encoding):
    f = field.ClassicField(encoding=encoding, width=16, depth=3, skip=0, view_width=8, pos_freqs=3,
                           dir_freqs=2, seed=7)
    # Raise the densities so that opacity and depth depend on the weights noticeably.
    f.params["sigma_feature.bias"] = mi.TensorXf(f.params["sigma_feature.bias"].numpy() + np.array(
        [[1.5]] + [[0.0]] * 16, np.float32))
    o = mi.Point3f(np.array([[0.0, 4.0, 0.3], [3.5, 1.0, 1.0], [-2.0, -3.0, 1.5]], np.float32).T)
    d = dr.normalize(-o + mi.Vector3f(0.1, -0.05, 0.0))
    weights = mi.Color3f(0.7, -0.4, 1.1)
    picks = [("layer0.weight", (2, 1)), ("layer1.bias", (3, 0)), ("sigma_feature.weight", (0, 4)),
             ("view.weight_dir", (5, 2)), ("rgb.bias", (1, 0)), ("layer2.weight", (9, 7))]
    for name in f.params:
        dr.enable_grad(f.params[name])
    dr.backward(_render_loss(f, o, d, weights))
    grads = {name: f.params[name].grad.numpy() for name, _ in picks}
    for name, idx in picks:
        base = f.params[name].numpy().astype(np.float64)
        eps = 3e-3  # small enough to stay off ReLU kinks, large for float32 round-off
        values = []
        for sign in (1, -1):
            pert = base.copy()
            pert[idx] += sign * eps
            g = field.ClassicField(**f.config())
            g.set_params({k: mi.TensorXf(v.numpy()) for k, v in f.params.items()})
            g.set_params({name: mi.TensorXf(pert.astype(np.float32))})
            values.append(float(_render_loss(g, o, d, weights).numpy()[0]))
        fd = (values[0] - values[1]) / (2 * eps)
        ad = float(grads[name][idx])
        assert ad == pytest.approx(fd, rel=0.02, abs=3e-4), (name, idx, ad, fd)


def test_checkpoint_round_trip(tmp_path, rng):
    f = field.ClassicField(**SMALL, seed=3)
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
    f = field.ClassicField(**SMALL)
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
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ValueError, match=r"other.npz is not a mi-nerf checkpoint"):
        checkpoint.load(other)


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    f = field.ClassicField(**SMALL)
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


def test_bad_field_configuration():
    with pytest.raises(ValueError, match="encoding"):
        field.ClassicField(encoding="fourier")
    with pytest.raises(ValueError, match="unknown field 'mystery'"):
        field.make_field("mystery")
    f = field.ClassicField(**SMALL)
    with pytest.raises(ValueError, match="shape"):
        f.set_params({"rgb.bias": mi.TensorXf(np.zeros((4, 1), np.float32))})
