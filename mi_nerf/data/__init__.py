"""Posed images: cameras and their rays (``cameras``), the field's frame (``frame``), image
files (``images``), a split in memory (``split``), one reader per format (``synthetic``:
NeRF-synthetic; ``capture``: Instant-NGP's and nerfstudio's transforms.json; ``colmap``: a
COLMAP model beside its images), and the ground truth this project renders (``scenes``,
``groundtruth``).

``load_split`` reads any of the formats: a folder with ``transforms_<split>.json`` is
NeRF-synthetic; one with a single ``transforms.json`` (or that file) a capture; one with
``images/`` and ``sparse/0`` (or ``sparse``) and no transforms.json a COLMAP capture.
"""
from __future__ import annotations

from pathlib import Path

from . import capture, colmap, synthetic
from .split import Split, write_poses

__all__ = ["Split", "format_of", "load_split", "write_poses"]


def load_split(folder, split: str = "train", background=(1.0, 1.0, 1.0), res: int | None = None,
               prefer_exr: bool = False, limit: int | None = None) -> Split:
    """The views of ``split`` (train, val or test) of the dataset or capture at ``folder``.

    Args:
        background: RGB in [0, 1] that transparent pixels are composited over.
        res: optional image width to box-filter down to (a whole divisor of the width).
        prefer_exr: NeRF-synthetic frames without an extension read EXR before PNG.
        limit: read only the first ``limit`` frames.
    """
    kind = format_of(folder, split)
    if kind == "capture":
        return capture.load_split(folder, split, background=background, res=res, limit=limit)
    if kind == "colmap":
        return colmap.load_split(folder, split, background=background, res=res, limit=limit)
    return synthetic.load_split(folder, split, background=background, res=res, prefer_exr=prefer_exr,
                                limit=limit)  # (a folder of no format: its error names the missing file)


def format_of(folder, split: str = "train") -> str | None:
    """The format ``load_split`` reads ``folder`` (or a transforms.json) as: "synthetic",
    "capture", "colmap", or None where it holds none of them."""
    folder = Path(folder)
    if (folder / f"transforms_{split}.json").is_file():
        return "synthetic"
    if capture.find(folder) is not None:
        return "capture"
    if colmap.find(folder) is not None:
        return "colmap"
    return None
