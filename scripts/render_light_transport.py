"""The README's "field in the light transport" figure and its costs: the showcase stage
(scenes/light_transport_stage.xml) with the trained field through the camera transport (the
field pasted over the nested path tracer's image), the path transport with the ``emissive``
and the ``lit`` appearance (scenes/nerf_light_transport.xml), and the field's exported mesh
path traced by Mitsuba (scenes/mesh_light_transport.xml), side by side.

    .venv/bin/python scripts/render_light_transport.py RUN [OUT_PNG] [--res 160 --spp 16]
                     [--mesh MESH.ply] [--costs]

Writes OUT_PNG (default docs/images/light_transport.png) and prints a markdown table of each
render's seconds (the first render of each kind is preceded by a 16x16 one that compiles its
kernels). The mesh is exported from RUN (``mi-nerf export``'s defaults) unless ``--mesh`` is
given. ``--costs`` adds the path transport with the field moved out of the scene (every segment
misses its box): the difference to the emissive render is the share of the time the field takes
(its marches, evaluations and shadow rays).
"""
import argparse
import tempfile
import time
from pathlib import Path

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.apps import export
from mi_nerf.data import images
from mi_nerf.render.placement import Placement
from mi_nerf.train import rundir

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("out", nargs="?", default="docs/images/light_transport.png")
p.add_argument("--res", type=int, default=160)
p.add_argument("--spp", type=int, default=16)
p.add_argument("--mesh", default=None, help="the exported mesh (default: exported from RUN into a temporary folder)")
p.add_argument("--costs", action="store_true", help="also time the path transport without the field")
args = p.parse_args()
ckpt = str(rundir.checkpoint_path(args.run))


def load(kind: str, res: int, spp: int):
    if kind == "mesh":
        return mi.load_file("scenes/mesh_light_transport.xml", mesh=mesh, res=str(res), spp=str(spp))
    transport, appearance = {"camera": ("camera", "emissive"), "lit": ("path", "lit")}.get(kind, ("path", "emissive"))
    scene = mi.load_file("scenes/nerf_light_transport.xml", checkpoint=ckpt, transport=transport,
                         appearance=appearance, res=str(res), spp=str(spp))
    if kind == "no field":  # the field's box far below the floor: no segment crosses it
        integrator = scene.integrator()
        integrator.renderer.placement = Placement(mi.ScalarTransform4f().translate([0.0, 0.0, -1e3]), integrator.frame)
    return scene


with tempfile.TemporaryDirectory() as tmp:
    mesh = args.mesh
    if mesh is None:
        mesh = str(Path(tmp) / "mesh.ply")
        export.export(ckpt, mesh)
    kinds = ["camera", "emissive", "lit", "mesh"] + (["no field"] if args.costs else [])
    tiles, seconds = {}, {}
    for kind in kinds:
        mi.render(load(kind, 16, 1))  # compiles the kernels of this kind
        scene = load(kind, args.res, args.spp)
        start = time.perf_counter()
        img = np.array(mi.render(scene), dtype=np.float32)
        seconds[kind] = time.perf_counter() - start
        tiles[kind] = np.clip(images.linear_to_srgb(img[..., :3]), 0, 1)
images.write_png(args.out, np.concatenate([tiles[k] for k in ("camera", "emissive", "lit", "mesh")], axis=1))
print(f"{args.res}x{args.res}, {args.spp} spp\n\n| render | seconds |\n|---|---|")
for kind in kinds:
    print(f"| {kind} | {seconds[kind]:.1f} |")
if args.costs:
    share = 1.0 - seconds["no field"] / seconds["emissive"]
    print(f"\nthe field's share of the emissive render: {100 * share:.0f}%")
print(f"wrote {args.out}")
