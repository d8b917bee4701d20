"""The command line: help, errors with exit status 2, and the render command."""
import subprocess
import sys

import numpy as np
import pytest

from conftest import SMALL, TINY_HASH
from mi_nerf.train import checkpoint
from mi_nerf.apps import cli
from mi_nerf import fields
from mi_nerf.data import images
from mi_nerf.errors import InputError


def run(*args):
    return subprocess.run([sys.executable, "-m", "mi_nerf", *args], capture_output=True, text=True)


def test_help_lists_commands_and_defaults(capsys):
    r = run("--help")  # the module runs as a program
    assert r.returncode == 0
    commands = ("dataset", "train", "eval", "render", "export", "bench", "demo")
    for command in commands:
        assert command in r.stdout

    def help_of(command):
        with pytest.raises(SystemExit) as exit_:
            cli.main([command, "--help"])
        assert exit_.value.code == 0, command
        return capsys.readouterr().out
    for command in commands:
        assert help_of(command).startswith(f"usage: mi-nerf {command}"), command
    text = " ".join(help_of("train").split())  # independent of line wrapping
    assert "--samples" in text and "192 for classic" in text and "5e-4 for classic" in text
    assert "(default: hash)" in text and "(default: 1024)" in text


def test_resume_refuses_settings_it_would_ignore(tiny_dataset, tmp_path, capsys):
    assert cli.main(["train", str(tiny_dataset), str(tmp_path / "r"), "--resume", "--lr", "0.1", "--minutes", "1"]) == 2
    err = capsys.readouterr().err
    assert "--lr cannot change" in err and "--minutes" not in err.split("cannot")[0]


def test_bugs_are_not_reported_as_user_errors(monkeypatch):
    """Only user errors become one line with status 2; a bug keeps its traceback."""
    def broken(args):
        raise ValueError("a bug")
    monkeypatch.setitem(cli.COMMANDS, "render", broken)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["render", "a.xml", "b.png"])

    def broken_while_handling(args):  # a bug in the handling of a user error is a bug too
        try:
            raise InputError("bad input")
        except InputError:
            raise RuntimeError("a bug in the handler")
    monkeypatch.setitem(cli.COMMANDS, "render", broken_while_handling)
    with pytest.raises(RuntimeError, match="a bug in the handler"):
        cli.main(["render", "a.xml", "b.png"])


@pytest.mark.parametrize("args, message", [
    (["dataset", "nope", "/tmp/x"], "unknown scene 'nope'"),
    (["train", "/nonexistent", "/tmp/r"], "transforms_train.json does not exist"),
    (["eval", "/nonexistent-run", "/tmp"], "checkpoint /nonexistent-run/checkpoint.npz does not exist"),
    (["render", "/nonexistent.xml", "out.png"], "scene file /nonexistent.xml does not exist"),
    (["bench", "/tmp", "/tmp/b", "--configs", "nope"], "unknown configuration(s) nope"),
])
def test_errors_are_one_line_and_exit_2(args, message, capsys):
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("mi-nerf: error: ") and message in err


def test_bad_option_values_are_rejected(capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_:  # argparse's own error
        cli.main(["dataset", "lego", str(tmp_path / "x"), "--res", "0"])
    assert exit_.value.code == 2 and "--res: must be at least 1" in capsys.readouterr().err
    assert cli.main(["--variant", "scalar_rgb", "dataset", "lego", str(tmp_path / "x")]) == 2
    assert "variant 'scalar_rgb' is not supported" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_render_scene_with_nerf_integrator(tmp_path):
    ckpt = tmp_path / "f.npz"
    checkpoint.save(ckpt, fields.ClassicField(**SMALL))
    xml = tmp_path / "s.xml"
    xml.write_text(f"""<scene version="3.0.0">
  <default name="res" value="8"/>
  <integrator type="nerf"><string name="checkpoint" value="{ckpt}"/><integer name="samples" value="8"/></integrator>
  <sensor type="perspective"><transform name="to_world"><lookat origin="4,0,1" target="0,0,0" up="0,0,1"/></transform>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
    <string name="pixel_format" value="rgba"/></film></sensor>
</scene>""")
    assert cli.main(["render", str(xml), str(tmp_path / "a.exr"), "-D", "res=6", "--spp", "1"]) == 0
    assert cli.main(["render", str(xml), str(tmp_path / "a.png"), "-D", "res=6"]) == 0
    exr, png = images.read_image(tmp_path / "a.exr"), images.read_image(tmp_path / "a.png")
    assert exr.shape == png.shape == (6, 6, 4)
    np.testing.assert_allclose(images.linear_to_srgb(exr[..., :3]), png[..., :3], atol=1 / 255 + 1e-6)
    assert cli.main(["render", str(xml), str(tmp_path / "a.jpg")]) == 2


def test_example_scene_renders_a_checkpoint_over_the_sky(tmp_path):
    """scenes/nerf_example.xml: a novel camera, the environment seen through the field."""
    ckpt = tmp_path / "f.npz"
    f = fields.HashField(**TINY_HASH)
    checkpoint.save(ckpt, f)
    out = tmp_path / "x.exr"
    assert cli.main(["render", "scenes/nerf_example.xml", str(out), "-D", f"checkpoint={ckpt}",
                     "-D", "res=8"]) == 0
    img = images.read_image(out)
    assert img.shape == (8, 8, 3) and np.all(np.isfinite(img)) and img.max() > 0


def test_unknown_field_option_is_a_user_error(tiny_dataset, tmp_path, capsys):
    assert cli.main(["train", str(tiny_dataset), str(tmp_path / "r"), "--field-option", "bogus=3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mi-nerf: error: field option") and "bogus" in err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("scene", ["nerf_in_scene", "capture_light_transport"])
def test_a_scene_with_the_field_placed_in_it_renders(scene, tmp_path):
    """scenes/nerf_in_scene.xml (the field moved by to_world, shapes and sky by a nested path
    tracer) and scenes/capture_light_transport.xml (the field cropped, turned and scaled into the
    stage, lit by its emitters)."""
    ckpt = tmp_path / "f.npz"
    checkpoint.save(ckpt, fields.HashField(**TINY_HASH))
    out = tmp_path / "s.exr"
    assert cli.main(["render", f"scenes/{scene}.xml", str(out), "-D", f"checkpoint={ckpt}",
                     "-D", "res=8", "-D", "spp=2"]) == 0
    img = images.read_image(out)
    assert img.shape == (8, 8, 3) and np.all(np.isfinite(img)) and img.min() > 0


def test_scene_errors_are_one_line_naming_file_line_and_parameter(tmp_path, capsys):
    """A bad nerf parameter in a scene file: Mitsuba's parser error without the Python
    traceback it embeds; a missing environment: the integrator's message, not Dr.Jit's wrapper
    of the custom operation it was raised in. Nothing is written."""
    film = '<sensor type="perspective"><film type="hdrfilm"><integer name="width" value="8"/>' \
           '<integer name="height" value="8"/></film></sensor>'
    bad = tmp_path / "bad.xml"
    bad.write_text(f'<scene version="3.0.0">\n<integrator type="nerf"><integer name="samples" value="0"/>'
                   f'</integrator>{film}</scene>')
    assert cli.main(["render", str(bad), str(tmp_path / "bad.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{bad} (line 2" in err and "samples must be at least 1 (got 0)" in err
    env = tmp_path / "env.xml"
    env.write_text(f'<scene version="3.0.0"><integrator type="nerf"><string name="background" '
                   f'value="environment"/></integrator>{film}</scene>')
    assert cli.main(["render", str(env), str(tmp_path / "env.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "background='environment', but the scene has no environment emitter" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.xml", "env.xml"]


def test_the_console_script_is_this_main():
    """pyproject.toml's ``mi-nerf`` entry point names ``apps.cli.main`` (a module moved without
    it would leave the installed command broken while every in-process test passes)."""
    import importlib
    import re
    from pathlib import Path
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    module, name = re.search(r'^mi-nerf = "([\w.]+):(\w+)"$', text, re.M).groups()
    assert getattr(importlib.import_module(module), name) is cli.main

