"""Rendering along a camera path: the frames are evaluation's images of the same cameras, the
video has the path's frame count and rate, and bad outputs are named."""
import json

import av
import imageio.v3 as iio
import numpy as np
import pytest

from mi_nerf.apps import cli, evaluate, video
from mi_nerf.data import camerapath, cameras, images

W, H, ANGLE = 16, 10, 0.7


@pytest.fixture
def run(field_run):
    return field_run


def path_of(poses, fps=5.0):
    fov = np.degrees(2 * np.arctan(np.tan(ANGLE / 2) * H / W))
    return camerapath.CameraPath(np.stack(poses), np.full(len(poses), fov), W, H, fps)


POSES = [cameras.look_at((3.0, -2.0, 1.2)), cameras.look_at((-1.0, -3.5, 0.5))]


def test_frames_are_evaluations_images_of_the_same_cameras(run, tmp_path):
    """A path written to nerfstudio's JSON and read back renders, frame by frame, what
    ``mi-nerf eval`` renders for those cameras (its field of view given vertically)."""
    camerapath.write(tmp_path / "p.json", path_of(POSES))
    info = video.render_path(run, camerapath.read(tmp_path / "p.json"), tmp_path / "frames", exr=True,
                             progress=False)
    assert info["frames"] == 2 and (info["width"], info["height"]) == (W, H)
    scene = evaluate.nerf_scene(run / "checkpoint.npz", POSES[0], W, H, ANGLE)
    for i, srgb, _, _ in evaluate.render_views(scene, POSES, progress=False):
        frame = images.read_image(tmp_path / "frames" / f"frame_{i:05d}.exr")
        np.testing.assert_allclose(images.linear_to_srgb(frame[..., :3]), srgb[..., :3], atol=1e-4)
        assert frame[..., :3].std() > 0.01   # the field is in view, not the background alone
    assert not np.allclose(*(images.read_image(tmp_path / "frames" / f"frame_{i:05d}.exr") for i in (0, 1)))


@pytest.mark.parametrize("name", ["out.mp4", "out.gif"])
def test_a_video_has_the_paths_frame_count_and_rate(run, tmp_path, name):
    video.render_path(run, path_of(POSES * 2, fps=5.0), tmp_path / name, progress=False)
    if name.endswith(".mp4"):
        with av.open(str(tmp_path / name)) as container:
            stream = container.streams.video[0]
            decoded = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
            assert float(stream.average_rate) == pytest.approx(5.0)
    else:
        decoded = list(iio.imread(tmp_path / name, index=None))
    assert len(decoded) == 4 and decoded[0].shape[:2] == (H, W)
    # Frames 0 and 2 are one camera, 0 and 1 two: the video holds the renders, in order.
    assert np.abs(decoded[0].astype(int) - decoded[2]).mean() < 3 < np.abs(decoded[0].astype(int) - decoded[1]).mean()


def test_bad_outputs_are_refused_and_nothing_is_lost(run, tmp_path):
    with pytest.raises(ValueError, match=r"output .*out.avi must be a video \(.mp4, .gif\) or a folder"):
        video.render_path(run, path_of(POSES), tmp_path / "out.avi", progress=False)
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "keep.txt").write_text("keep")
    with pytest.raises(FileExistsError, match="taken already exists and is not empty"):
        video.render_path(run, path_of(POSES), tmp_path / "taken", progress=False)
    assert (tmp_path / "taken" / "keep.txt").read_text() == "keep"
    with pytest.raises(FileNotFoundError, match="nothing is neither a run folder"):
        video.render_path(tmp_path / "nothing", path_of(POSES), tmp_path / "v.mp4", progress=False)
    assert not (tmp_path / "v.mp4").exists()


def test_the_command_renders_a_run_along_a_path_and_names_bad_input(run, tmp_path, capsys):
    doc = path_of(POSES).to_json()
    (tmp_path / "p.json").write_text(json.dumps(doc))
    assert cli.main(["render", str(run), str(tmp_path / "v.mp4"), "--camera-path", str(tmp_path / "p.json"),
                     "--res", "8"]) == 0
    assert "2 frames at 8x5, 5 fps" in capsys.readouterr().out
    (tmp_path / "empty.json").write_text(json.dumps({**doc, "camera_path": []}))
    for args, message in [
        ([str(run), str(tmp_path / "w.mp4"), "--camera-path", str(tmp_path / "empty.json")], "has no frames"),
        ([str(tmp_path / "none"), str(tmp_path / "w.mp4"), "--camera-path", str(tmp_path / "p.json")],
         "is neither a run folder"),
        ([str(run), str(tmp_path / "w.mov"), "--camera-path", str(tmp_path / "p.json")], "must be a video"),
        ([str(run), str(tmp_path / "w.mp4"), "--camera-path", str(tmp_path / "no.json")], "does not exist"),
    ]:
        assert cli.main(["render", *args]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
    assert not (tmp_path / "w.mp4").exists()
