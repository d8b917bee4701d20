"""Regenerate the scene files in scenes/ from the builder in mi_nerf/scenes.py.

    .venv/bin/python scripts/build_scenes.py
"""
import mitsuba as mi

mi.set_variant("scalar_rgb")

from mi_nerf import scenes  # noqa: E402

if __name__ == "__main__":
    for path in scenes.write_all():
        print(path)
