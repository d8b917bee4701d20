"""Poses from photos (``mi-nerf poses``): rendered photos of a textured room register and their
poses align with the true ones; the capture it writes reads as any; bad input is named and
leaves nothing behind; a video's frames are sampled evenly."""
import json

import imageio.v3 as iio
import numpy as np
import pytest

import captures
from mi_nerf import data
from mi_nerf.apps import cli, poses
from mi_nerf.errors import InputError
from mi_nerf.train import poses as pose_math


@pytest.mark.slow
def test_photos_register_and_their_poses_align(tmp_path):
    """16 photos (240x180) around the textured room: all register; after the similarity that
    best aligns the camera centres (Umeyama), rotations within 0.5 degrees and centres within
    1% of the orbit's diameter on average (measured: 0.27 degrees, 0.34%); the capture reads
    with the recovered poses and COLMAP's camera (focal length 0.8 x 180 = 144 px, to 5%; measured
    0.3-2.2%: the multi-threaded mapping is not deterministic)."""
    truth = captures.render_textured(tmp_path / "photos", frames=16, width=240, height=180)
    summary = poses.run_poses(tmp_path / "photos", tmp_path / "capture", show_progress=False)
    assert summary["registered"] == 16 and summary["matcher"] == "exhaustive", summary
    assert summary["reprojection_error"] < 1.0 and summary["points"] > 200, summary
    recovered = []
    for split in ("train", "test"):
        views = data.load_split(tmp_path / "capture", split)
        recovered += [(int(f.stem[6:]), c2w, k) for f, c2w, k in zip(views.files, views.poses, views.intrinsics)]
    index, c2w, intrinsics = zip(*sorted(recovered, key=lambda r: r[0]))
    assert list(index) == list(range(16))
    c2w = np.array(c2w)
    aligned = pose_math.transform(pose_math.align(c2w, truth), c2w)
    rotation, position = pose_math.errors(aligned, truth)
    diameter = 2.0 * np.linalg.norm(truth[:, :3, 3] - truth[:, :3, 3].mean(0), axis=1).max()
    assert rotation.mean() < 0.5 and position.mean() / diameter < 0.01, (rotation, position / diameter)
    np.testing.assert_allclose(np.array(intrinsics)[:, :2], 144.0, rtol=0.05)
    on_disk = sorted(p.name for p in (tmp_path / "capture").iterdir())
    assert on_disk == ["database.db", "images", "sparse", "transforms.json"], on_disk
    assert len(json.loads((tmp_path / "capture" / "transforms.json").read_text())["frames"]) == 16


def _photos(folder, count, size=(24, 32)):
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(count):
        iio.imwrite(folder / f"p{i}.png", rng.integers(0, 255, (*size, 3), dtype=np.uint8))


def test_too_few_photos_unreadable_ones_and_a_used_folder_are_named(tmp_path, capsys):
    """One line each, naming the folder or file (photos of two sizes too: one camera is one size);
    no capture and no partial folder is left."""
    _photos(tmp_path / "two", 2)
    with pytest.raises(InputError, match="two holds 2 images .* needs at least 3"):
        poses.run_poses(tmp_path / "two", tmp_path / "out")
    _photos(tmp_path / "bad", 3)
    (tmp_path / "bad" / "p1.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match="p1.png is not a readable image"):
        poses.run_poses(tmp_path / "bad", tmp_path / "out")
    _photos(tmp_path / "sizes", 4)
    iio.imwrite(tmp_path / "sizes" / "p9.png", np.zeros((32, 48, 3), np.uint8))
    with pytest.raises(InputError, match=r"sizes are of 2 sizes \(4 of \d+x\d+, 1 like p9.png of 48x32\)"):
        poses.run_poses(tmp_path / "sizes", tmp_path / "out")
    (tmp_path / "used").mkdir()
    (tmp_path / "used" / "keep.txt").write_text("mine")
    assert cli.main(["poses", str(tmp_path / "two"), str(tmp_path / "used")]) == 2
    assert "used exists and is not empty" in capsys.readouterr().err
    assert (tmp_path / "used" / "keep.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad", "sizes", "two", "used"]


def test_photos_that_do_not_register_say_so(tmp_path):
    """Noise without overlap: the mapping stage is named, with the count registered."""
    _photos(tmp_path / "noise", 4, size=(64, 64))
    with pytest.raises(InputError, match=r"poses: mapping registered \d of the 4 images"):
        poses.run_poses(tmp_path / "noise", tmp_path / "out", show_progress=False)
    assert not (tmp_path / "out").exists() and len(list(tmp_path.iterdir())) == 1


def test_a_videos_frames_are_sampled_evenly(tmp_path):
    """``frames`` of a 20-frame video, evenly spaced, in order, at its size."""
    video = tmp_path / "clip.mp4"
    frames = np.zeros((20, 32, 48, 3), np.uint8)
    frames[:, :, :, 0] = (np.arange(20) * 12)[:, None, None]   # the frame's index, in red
    iio.imwrite(video, frames, plugin="pyav", codec="mpeg4", fps=10)
    names = poses._video_frames(video, tmp_path / "images", 5)
    assert names == [f"frame_{i:05d}.jpg" for i in (0, 5, 10, 14, 19)]
    red = [iio.imread(tmp_path / "images" / n)[..., 0].mean() for n in names]
    np.testing.assert_allclose(red, [i * 12 for i in (0, 5, 10, 14, 19)], atol=8)
    assert iio.imread(tmp_path / "images" / names[0]).shape == (32, 48, 3)
    with pytest.raises(InputError, match="frames must be at least 3"):
        poses._video_frames(video, tmp_path / "again", 2)
