"""Render a small preview of every scene in scenes/ with Mitsuba's path tracer (for the README).

    .venv/bin/python scripts/render_previews.py [OUT_PNG]      (default docs/images/scenes.png)
"""
import sys

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.data import cameras, images, scenes

SIZE, SPP = 160, 64

if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "docs/images/scenes.png"
    tiles = []
    c2w = cameras.look_at((3.2, -2.2, 1.9))
    for name in scenes.SCENES:
        scene = mi.load_file(str(scenes.resolve(name)))
        sensor = mi.load_dict(cameras.perspective_sensor_dict(c2w, SIZE, SIZE, cameras.DEFAULT_CAMERA_ANGLE_X, spp=SPP))
        rgba = np.array(mi.render(scene, sensor=sensor, spp=SPP), dtype=np.float32)
        a = np.clip(rgba[..., 3:4], 0, 1)
        straight = np.where(a > 1e-6, rgba[..., :3] / np.maximum(a, 1e-6), 0.0)
        tiles.append(np.clip(images.linear_to_srgb(straight), 0, 1) * a + (1 - a))  # over white
        print(name)
    images.write_png(out, np.concatenate(tiles, axis=1))
    print(out, "(" + ", ".join(scenes.SCENES) + ")")
