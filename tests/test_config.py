"""TrainConfig: the fields' defaults, checks, the range from the data, the settings parsers,
and mi-nerf train's options made from the settings' documentation."""
import argparse
from dataclasses import asdict, fields

import numpy as np
import pytest

from mi_nerf import data, train
from mi_nerf.apps import cli, cli_render
from mi_nerf.train import config, schedule


def _train_options():
    """mi-nerf train's argparse actions by dest."""
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices["train"]._actions}


def test_each_documented_setting_is_one_option_of_train():
    """Every setting with a help is an option, whose help states its default; the rest are not;
    given on the command line, a value reaches TrainConfig as that setting parses it."""
    actions = _train_options()
    documented = [s for s in fields(train.TrainConfig) if s.metadata.get("help") is not None]
    assert {s.name for s in documented} == set(actions) - {"help", "data", "run", "resume", *cli_render.VIEW_OPTIONS}
    assert "grid_threshold" not in actions and "grid_warmup" not in actions
    assert actions["samples"].help.endswith("(default: 192 for classic, 256 for hash)")
    assert actions["pose_lr"].help.endswith("(default: 0.005)")
    assert actions["field"].choices == ("classic", "hash")
    assert "--field-option" in actions["field_options"].option_strings
    args = cli.build_parser().parse_args(["train", "D", "R", "--samples", "64", "--no-occupancy", "--background",
                                          "0.5", "--field-option", "levels=8", "--field", "classic"])
    assert (args.samples, args.occupancy, args.background, args.field_options) == (64, False, (0.5,) * 3,
                                                                                   [("levels", "8")])
    assert args.lr is None and args.refine_poses is None  # not given: TrainConfig decides
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["train", "D", "R", "--samples", "0"])
    # --view is the viewer's, not a setting: off by default, its share a fraction
    args = cli.build_parser().parse_args(["train", "D", "R", "--view", "--view-share", "0.3"])
    assert (args.view, args.view_share, args.view_port) == (True, 0.3, 7007)
    assert cli.build_parser().parse_args(["train", "D", "R"]).view is False
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["train", "D", "R", "--view-share", "1.5"])


def test_settings_parse_numbers_words_and_text():
    assert [config.parse_value(t) for t in ("8", "-3", "2.5", "1e-2", "sample")] == [8, -3, 2.5, 0.01, "sample"]
    assert config.parse_settings("levels=16,lr=1e-2,refine_poses=true,exposure=None,shading=sample,") == dict(
        levels=16, lr=0.01, refine_poses=True, exposure=None, shading="sample")
    assert config.parse_settings("") == {}


def test_bad_configuration(tiny_dataset, tmp_path):
    with pytest.raises(ValueError, match="batch must be at least 1"):
        train.train(tiny_dataset, tmp_path / "r", train.TrainConfig(batch=0), progress=False)
    with pytest.raises(ValueError, match="near < far"):
        train.train(tiny_dataset, tmp_path / "r", train.TrainConfig(near=3, far=1), progress=False)
    assert not (tmp_path / "r").exists()


def test_distortion_settings(tiny_dataset, tmp_path):
    """On for hash (with its grid) from half-way through the budget, off for classic (the
    report's loss) and without a grid; a run saved before the setting existed resumes
    without it; bad settings are refused."""
    assert train.TrainConfig(field="hash").distortion == 0.002
    assert train.TrainConfig(field="hash", occupancy=False).distortion == 0.0
    assert train.TrainConfig(field="classic").distortion == 0.0
    old = {k: v for k, v in asdict(train.TrainConfig(field="hash")).items() if not k.startswith("distortion")}
    assert train.TrainConfig.from_dict(old, "config.json").distortion == 0.0
    # From half-way through the budget (a resumed run switches where its progress says).
    c = train.TrainConfig(field="hash")
    assert c.distortion_from == 0.5
    assert [schedule.distortion_weight(c, p) for p in (0.0, 0.49, 0.5, 1.0)] == [0.0, 0.0, 0.002, 0.002]
    for bad, match in ((dict(distortion=-1.0), "distortion must be >= 0"),
                       (dict(distortion_from=1.5), "distortion_from must be in"),
                       (dict(distortion=0.01, occupancy=False), "distortion needs the occupancy grid")):
        with pytest.raises(ValueError, match=match):
            train.train(tiny_dataset, tmp_path / "r", train.TrainConfig(**bad), progress=False)
    assert not (tmp_path / "r").exists()


def test_the_range_and_box_come_from_the_data():
    """Unset near, far and bound take the split's; a longer range takes more steps for the
    same step length, unless the samples were given; given values stay."""
    split = data.Split(images=np.zeros((1, 2, 2, 3), np.float32), alpha=np.ones((1, 2, 2), np.float32),
                       poses=np.eye(4)[None], camera_angle_x=0.7, near=0.5, far=12.5, bound=6.0)
    c = train.TrainConfig()
    c.take_range(split)
    assert (c.near, c.far, c.bound, c.samples) == (0.5, 12.5, 6.0, 256 * 3)
    c.take_range(split)
    assert c.samples == 256 * 3                      # once
    given = train.TrainConfig(samples=100, bound=2.0)
    given.take_range(split)
    assert (given.samples, given.bound) == (100, 2.0)
    standard = train.TrainConfig()
    standard.take_range(data.Split(images=split.images, alpha=split.alpha, poses=split.poses, camera_angle_x=0.7,
                                   near=2.0 * (1 + 1e-9), far=6.0 * (1 + 1e-9)))
    assert (standard.samples, standard.bound) == (256, 1.5)
