"""The README's "capture relit" figure: a capture's field (trained with ``--materials``; the test
captures' room, its light learned) cropped to its table and placed in the light-transport stage
(scenes/capture_light_transport.xml), side by side: emissive (the light it was photographed in,
which the stage's light does not change) and lit (its learned albedo and coat under the stage's
area light: its shadow on the floor, its reflection in the mirror).

    .venv/bin/python scripts/render_capture_relit.py RUN [OUT_PNG] [--res 240 --spp 64]

Writes OUT_PNG (default docs/images/capture_relit.png) and prints each render's seconds (after
a 16x16 render that compiles its kernels).
"""
import argparse
import time

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.data import images
from mi_nerf.train import rundir

SCENE = "scenes/capture_light_transport.xml"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run")
    p.add_argument("out", nargs="?", default="docs/images/capture_relit.png")
    p.add_argument("--res", type=int, default=240)
    p.add_argument("--spp", type=int, default=64)
    args = p.parse_args()
    ckpt = str(rundir.checkpoint_path(args.run))
    tiles = []
    for appearance in ("emissive", "lit"):
        mi.render(mi.load_file(SCENE, checkpoint=ckpt, appearance=appearance, res="16", spp="1"))
        scene = mi.load_file(SCENE, checkpoint=ckpt, appearance=appearance, res=str(args.res), spp=str(args.spp))
        start = time.perf_counter()
        img = np.array(mi.render(scene), dtype=np.float32)
        print(f"{appearance}: {time.perf_counter() - start:.1f} s ({args.res}x{args.res}, {args.spp} spp)")
        tiles.append(np.clip(images.linear_to_srgb(img[..., :3]), 0, 1))
    images.write_png(args.out, np.concatenate(tiles, axis=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
