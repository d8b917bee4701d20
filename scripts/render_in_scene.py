"""The README's "field in a scene" figure: a trained run placed on a floor beside a gold sphere
(scenes/nerf_in_scene.xml: the nerf integrator with a nested path tracer), and the same run
exported as a mesh and path traced with shadows (scenes/mesh_in_scene.xml).

    .venv/bin/python scripts/render_in_scene.py RUN [OUT_PNG]   (default docs/images/in_scene.png)

Prints the time of each render and the mesh's size.
"""
import sys
import tempfile
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.apps import export
from mi_nerf.data import images
from mi_nerf.train import rundir

RES, SPP = 256, 64


def render(xml, **defines):
    start = time.perf_counter()
    img = np.array(mi.render(mi.load_file(xml, res=str(RES), spp=str(SPP), **defines)), dtype=np.float32)
    print(f"{xml}: {time.perf_counter() - start:.1f} s at {RES}x{RES}, {SPP} spp")
    return np.clip(images.linear_to_srgb(img[..., :3]), 0, 1)


if __name__ == "__main__":
    run = Path(sys.argv[1])
    out = sys.argv[2] if len(sys.argv) > 2 else "docs/images/in_scene.png"
    ckpt = rundir.checkpoint_path(run)
    with tempfile.TemporaryDirectory() as tmp:
        mesh = Path(tmp) / "field.ply"
        info = export.export(ckpt, mesh)
        print(f"mesh: {info['vertices']} vertices, {info['faces']} triangles at density {info['threshold']:.3g}")
        tiles = [render("scenes/nerf_in_scene.xml", checkpoint=str(ckpt)),
                 render("scenes/mesh_in_scene.xml", mesh=str(mesh))]
    images.write_png(out, np.concatenate(tiles, axis=1))
    print(out)
