import contextlib
import os
import shutil
import socket
import types

os.environ.setdefault("MI_NERF_VARIANT", "llvm_ad_rgb")


import numpy as np  # noqa: E402
import pytest  # noqa: E402

import mi_nerf  # noqa: E402,F401  (sets the variant, registers the integrator)
from mi_nerf.data import groundtruth, scenes  # noqa: E402

SMALL = dict(width=32, depth=3, skip=0, view_width=16, pos_freqs=4, dir_freqs=2)
# A hash field small enough to compile and train in seconds.
TINY_HASH = dict(levels=4, features=2, log2_table=12, base_resolution=4, max_resolution=32, hidden=16,
                 color_hidden=16)
# The same with more channels (7 geometry features, spherical harmonics of degree 2).
FEATURED_HASH = dict(TINY_HASH, geo_features=7, sh_degree=2)
# Training of that field in a few seconds: a 16^3 grid and one ray count for every step.
# (``batch_samples=1`` sizes every step at the fewest rays, ``schedule.MIN_RAYS`` = 256: Dr.Jit
# compiles kernels anew for new array sizes, and with the default 2^15 samples per step the
# ray count follows each scene's samples per ray, up to 16 384 rays a step from images of a
# few thousand pixels, so that every test compiled its own kernels.)
TINY_TRAINING = dict(field="hash", field_options=TINY_HASH, batch=256, batch_samples=1, batch_growth=1.0,
                     grid_resolution=16, checkpoint_every=10 ** 6)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A 32x32 lego dataset with a few views, rendered once per test session."""
    out = tmp_path_factory.mktemp("data") / "lego"
    spec = groundtruth.DatasetSpec(scene=str(scenes.resolve("lego")), res=32, train=8, val=1,
                                   test=2, spp=8, exr=True)
    groundtruth.render_dataset("lego", out, spec, progress=False)
    return out


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def copy(tiny_dataset, tmp_path):
    """A copy of ``tiny_dataset`` that a test may edit or break."""
    dst = tmp_path / "copy"
    shutil.copytree(tiny_dataset, dst)
    return dst


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    """A run folder of a small classic field with some density (not only background)."""
    import mitsuba as mi
    from mi_nerf import fields
    from mi_nerf.train import checkpoint
    f = fields.ClassicField(**SMALL, seed=4)
    b = f.params["sigma_feature.bias"].numpy().copy()
    b[0, 0] = 0.3
    f.set_params({"sigma_feature.bias": mi.TensorXf(b)})
    folder = tmp_path_factory.mktemp("run")
    checkpoint.save(folder / "checkpoint.npz", f)
    return folder


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now (for the viewer's tests)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class StandInClient:
    """What the viewer uses of viser's client: its camera, its scene's background, atomic."""

    def __init__(self, client_id=1):
        self.client_id = client_id
        self.camera = types.SimpleNamespace(wxyz=np.array([1.0, 0, 0, 0]), position=np.zeros(3), fov=0.6,
                                            aspect=1.5, on_update=lambda f: setattr(self, "moved", f))
        self.frames = []
        self.scene = types.SimpleNamespace(set_background_image=lambda image, **kw: self.frames.append(image))

    @contextlib.contextmanager
    def atomic(self):
        yield
