"""Regenerate the scene files in scenes/ from the builder in mi_nerf/scenes.py.

    .venv/bin/python scripts/build_scenes.py
"""
from mi_nerf.data import scenes

if __name__ == "__main__":
    for path in scenes.write_all():
        print(path)
