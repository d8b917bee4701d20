"""The light a dataset's views were taken under, recorded beside its transforms.

``record`` writes ``light.xml`` into a dataset folder: a Mitsuba scene that holds the emitters
of the scene the views were rendered from (its top-level ``<emitter>`` elements and its
shapes that carry an ``<emitter>``, in the scene's own coordinates, the data's), with every
file they name (``sky.exr``) copied beside it, and the ``<default>`` values they use.
``mi.load_file`` reads it as it reads any scene, and a scene can include it. What the
dataset's scene holds besides its emitters is the object the field models; other
geometry that shadows or lights it (a floor, walls) is not recorded.

``path_of(folder)`` is the file, or None where the light is unknown: a capture, a folder of
photos posed by ``mi-nerf poses``, a dataset rendered before datasets recorded their light.
"""
from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

from .images import atomic_write_text
from ..errors import InputError

FILE = "light.xml"


def path_of(folder) -> Path | None:
    """The dataset's ``light.xml``, or None where it recorded no light."""
    path = Path(folder) / FILE
    return path if path.is_file() else None


def emitters_of(scene_xml) -> list:
    """The elements of a scene file that emit light: top-level emitters and emitting shapes
    (``xml.etree`` elements), after the ``<default>`` elements they use."""
    scene_xml = Path(scene_xml)
    try:
        root = ET.parse(scene_xml).getroot()
    except (ET.ParseError, OSError) as e:
        raise InputError(f"cannot read the scene {scene_xml} to record its light: {e}") from None
    emitting = [el for el in root if el.tag == "emitter" or (el.tag == "shape" and el.find("emitter") is not None)]
    text = "".join(ET.tostring(el, encoding="unicode") for el in emitting)
    return [el for el in root if el.tag == "default" and f"${el.get('name')}" in text] + emitting


def record(scene_xml, folder) -> Path | None:
    """Write ``folder/light.xml`` (the emitters of ``scene_xml``) and copy the files they
    name; returns its path, or None for a scene without emitters (nothing is written)."""
    scene_xml, folder = Path(scene_xml), Path(folder)
    elements = emitters_of(scene_xml)
    if not any(el.tag != "default" for el in elements):
        return None
    root = ET.Element("scene", version="3.0.0")
    for el in elements:
        for string in el.iter("string"):
            if string.get("name") == "filename":
                string.set("value", _copy(scene_xml.parent, string.get("value", ""), folder, scene_xml))
        root.append(el)
    ET.indent(root)
    text = (f'<?xml version="1.0" encoding="utf-8"?>\n<!-- The light of {scene_xml.name}, the scene this '
            f'dataset was rendered from (its emitters, in its coordinates). -->\n'
            + ET.tostring(root, encoding="unicode") + "\n")
    out = folder / FILE
    atomic_write_text(out, text)
    return out


def _copy(source_dir: Path, name: str, folder: Path, scene_xml: Path) -> str:
    """Copy the file an emitter names (relative to its scene) into ``folder``; its new name."""
    src = Path(name) if Path(name).is_absolute() else source_dir / name
    if not src.is_file():
        raise InputError(f"{scene_xml}: an emitter names {name!r}, which does not exist")
    dst = folder / src.name
    if not dst.exists() or dst.stat().st_size != src.stat().st_size:
        tmp = dst.with_name(dst.name + ".tmp")
        shutil.copyfile(src, tmp)
        tmp.replace(dst)
    return src.name
