"""Dense layers: the per-sample (cooperative vector) layers against numpy."""
import mitsuba as mi
import numpy as np

from mi_nerf.fields import mlp


def test_per_sample_layers_match_numpy(rng):
    """``mlp.per_sample``: layers with a ReLU between them, against float64 numpy."""
    sizes = [5, 9, 7, 3]
    params, ref = {}, rng.normal(size=(sizes[0], 40))
    x = [mi.Float(v) for v in ref.astype(np.float32)]
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        w, bias = rng.normal(size=(b, a)), rng.normal(size=(b, 1))
        params[f"l{i}.weight"], params[f"l{i}.bias"] = mi.TensorXf(w.astype(np.float32)), mi.TensorXf(
            bias.astype(np.float32))
        ref = (np.maximum(ref, 0.0) if i else ref)
        ref = w @ ref + bias
    out = mlp.per_sample(params, ["l0", "l1", "l2"], x)
    np.testing.assert_allclose(np.array([np.array(v) for v in out]), ref, rtol=1e-4, atol=1e-4)
