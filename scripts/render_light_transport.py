"""The README's "field in the light transport" figure: scenes/nerf_light_transport.xml with the
camera transport (the field pasted over the nested path tracer's image) beside the path
transport (the field's shadow, its reflection in the mirror, its image through the glass).

    .venv/bin/python scripts/render_light_transport.py RUN [OUT_PNG] [--res 160 --spp 16]

Writes OUT_PNG (default docs/images/light_transport.png) and prints each render's time.
"""
import argparse
import time

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.data import images
from mi_nerf.train import rundir

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("out", nargs="?", default="docs/images/light_transport.png")
p.add_argument("--res", type=int, default=160)
p.add_argument("--spp", type=int, default=16)
args = p.parse_args()

tiles = []
for transport in ("camera", "path"):
    scene = mi.load_file("scenes/nerf_light_transport.xml", checkpoint=str(rundir.checkpoint_path(args.run)),
                         transport=transport, res=str(args.res), spp=str(args.spp))
    start = time.perf_counter()
    img = np.array(mi.render(scene), dtype=np.float32)
    print(f"transport={transport}: {time.perf_counter() - start:.1f} s at {args.res}x{args.res}, {args.spp} spp")
    tiles.append(np.clip(images.linear_to_srgb(img[..., :3]), 0, 1))
images.write_png(args.out, np.concatenate(tiles, axis=1))
print(f"wrote {args.out}")
