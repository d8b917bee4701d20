"""Datasets record their light (``data.light``): the emitters of their scene as a Mitsuba scene
beside the transforms, the files they name copied."""
import mitsuba as mi
import numpy as np
import pytest

from mi_nerf.data import images, light
from mi_nerf.errors import InputError

SCENE = """<scene version="3.0.0">
  <default name="power" value="3.5"/>
  <default name="unused" value="1"/>
  <integrator type="path"/>
  <emitter type="envmap"><string name="filename" value="maps/sky.exr"/><float name="scale" value="0.5"/></emitter>
  <emitter type="point"><point name="position" value="1, 2, 3"/><rgb name="intensity" value="$power"/></emitter>
  <shape type="rectangle"><emitter type="area"><rgb name="radiance" value="2"/></emitter></shape>
  <shape type="sphere"><bsdf type="diffuse"/></shape>
</scene>
"""


@pytest.fixture
def scene(tmp_path):
    (tmp_path / "maps").mkdir()
    images.write_exr(tmp_path / "maps" / "sky.exr", np.full((8, 16, 3), 0.25, np.float32))
    path = tmp_path / "scene.xml"
    path.write_text(SCENE)
    return path


def test_the_light_of_a_scene_is_its_emitters_and_their_files(scene, tmp_path):
    out = tmp_path / "data"
    out.mkdir()
    path = light.record(scene, out)
    assert path == light.path_of(out) == out / "light.xml"
    assert (out / "sky.exr").is_file()
    text = path.read_text()
    assert 'name="power"' in text and "unused" not in text and "sphere" not in text
    loaded = mi.load_file(str(path))
    kinds = sorted(type(e).__name__ for e in loaded.emitters())
    assert len(kinds) == 3 and len(loaded.shapes()) == 1  # envmap, point, the emitting rectangle
    point = [e for e in loaded.emitters() if "Point" in str(e)][0]
    assert np.allclose(mi.traverse(point)["intensity.value"], 3.5)


def test_a_scene_without_emitters_records_nothing(tmp_path):
    path = tmp_path / "dark.xml"
    path.write_text('<scene version="3.0.0"><shape type="sphere"/></scene>')
    assert light.record(path, tmp_path) is None and light.path_of(tmp_path) is None


def test_an_emitter_naming_a_missing_file_is_refused_by_name(tmp_path):
    path = tmp_path / "bad.xml"
    path.write_text('<scene version="3.0.0"><emitter type="envmap"><string name="filename" value="nope.exr"/>'
                    '</emitter></scene>')
    with pytest.raises(InputError, match="bad.xml.*nope.exr"):
        light.record(path, tmp_path)


def test_a_rendered_dataset_records_the_sky_it_was_lit_by(tiny_dataset):
    loaded = mi.load_file(str(light.path_of(tiny_dataset)))
    assert len(loaded.emitters()) == 1 and loaded.environment() is not None
    assert (tiny_dataset / "sky.exr").is_file()
