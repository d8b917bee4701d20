"""The ``mi-nerf render`` and ``mi-nerf view`` commands: a scene file to an image, a run or a
scene along a camera path to a video (``video``), and the live viewer (``viewer``), also in
training (``mi-nerf train --view``: ``trainview``). ``cli`` builds the parser and runs them;
its option types are passed in."""
from __future__ import annotations

import math
from pathlib import Path

import mitsuba as mi
import numpy as np

from .. import data
from ..data import camerapath, images
from ..errors import InputError, MissingFileError, scene_message
from . import trainview, video
from .viewer import Viewer, check_port

VIEW_OPTIONS = ("view", "view_port", "view_share")   # mi-nerf train's options that are not settings


def render_parser(sub, fmt, define, positive_int) -> None:
    """``mi-nerf render``: a scene file, or a run or scene along a camera path."""
    r = sub.add_parser("render", formatter_class=fmt,
                       help="render a scene XML, or a run or scene along a camera path into a video",
                       description="Render a Mitsuba scene file into OUT.png (sRGB) or OUT.exr (linear); or, with "
                                   "--camera-path, SOURCE (a run folder, a checkpoint or a scene XML with the nerf "
                                   "integrator) along the path into OUT.mp4, OUT.gif or a new folder OUT of frames.")
    r.add_argument("scene", metavar="SOURCE")
    r.add_argument("out")
    r.add_argument("-D", dest="defines", type=define, action="append", default=[],
                   metavar="KEY=VALUE", help="override a <default> of the scene file")
    r.add_argument("--spp", type=positive_int, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("--camera-path", default=None, metavar="PATH",
                   help="nerfstudio's camera-path JSON (poses in the data's coordinates), or a dataset or capture "
                        "folder: the default path of its training cameras (an orbit, or a path through them)")
    r.add_argument("--res", type=positive_int, default=None,
                   help="with --camera-path: the frames' width (the height follows; default: the path's)")
    r.add_argument("--exr", action="store_true", help="with --camera-path and a folder OUT: linear EXR frames")


def view_parser(sub, fmt, positive_int, positive_float) -> None:
    """``mi-nerf view``: the live viewer."""
    v = sub.add_parser("view", formatter_class=fmt, help="look at a run (or a scene with the nerf integrator) live "
                                                         "in the browser",
                       description="Serve a live view of SOURCE (a run folder, a checkpoint or a scene XML with the "
                                   "nerf integrator) on http://localhost:PORT (viser): fly anywhere, RGB, depth or "
                                   "opacity, save views, record a camera path for mi-nerf render.")
    v.add_argument("scene", metavar="SOURCE")
    v.add_argument("--data", default=None, help="the dataset or capture it was trained on: its cameras as frustums")
    v.add_argument("--port", type=positive_int, default=7007, help="the port on localhost")
    v.add_argument("--max-width", type=positive_int, default=512, help="the width of a frame at rest")
    v.add_argument("--fps", type=positive_float, default=10.0, help="the frame rate to keep while the camera moves")


def cmd_render(args):
    if args.camera_path is not None:
        return _render_path(args)
    path = Path(args.scene)
    if not path.is_file():
        raise MissingFileError(f"scene file {path} does not exist")
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".exr"):
        raise InputError(f"output {out} must end in .png (sRGB) or .exr (linear); a video needs --camera-path")
    try:
        scene = mi.load_file(str(path), **dict(args.defines))
    except Exception as e:
        raise InputError(f"Mitsuba cannot load {path}: {scene_message(e)}") from None
    img = np.array(mi.render(scene, spp=args.spp or 0), dtype=np.float32)
    if out.suffix.lower() == ".exr":
        images.write_exr(out, img[..., :4] if img.shape[-1] >= 4 else img[..., :3])
    else:
        rgb = images.linear_to_srgb(img[..., :3])
        images.write_png(out, np.concatenate([rgb, img[..., 3:4]], -1) if img.shape[-1] >= 4 else rgb)
    print(f"{out}: {img.shape[1]}x{img.shape[0]}")


def _render_path(args):
    video.output_kind(args.out)  # a bad output fails before anything is read
    if args.defines:
        raise InputError("-D applies to a single scene render, not with --camera-path")
    source = Path(args.camera_path)
    if source.is_dir() and data.format_of(source) is not None:
        path = camerapath.default_path(data.load_split(source, "train"))
    else:
        path = camerapath.read(source)
    info = video.render_path(args.scene, path, args.out, res=args.res, spp=args.spp, exr=args.exr)
    print(f"{args.out}: {info['frames']} frames at {info['width']}x{info['height']}, {info['fps']:g} fps, "
          f"{info['seconds_per_frame']:.2f} s per frame")


def cmd_view(args):
    viewer = Viewer(args.scene, data=args.data, port=args.port, max_width=args.max_width, fps=args.fps)
    print(f"mi-nerf view: {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        viewer.stopped.wait()
    finally:
        viewer.stop()


def train_view_arguments(t, positive_int) -> None:
    """``mi-nerf train``'s --view options."""
    t.add_argument("--view", action="store_true",
                   help="serve the live view of the field as it trains on http://localhost:PORT (mi-nerf view's page: "
                        "the step, loss, PSNR and time left shown); it stays open after training until Ctrl-C")
    t.add_argument("--view-port", type=positive_int, default=7007, help="with --view: the port on localhost")
    t.add_argument("--view-share", type=_share, default=trainview.SHARE,
                   help="with --view: the share of the time the view may take from training (the page can change it)")


def _share(text: str) -> float:
    import argparse
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a share between 0 and 1, got {text!r}")
    return value


class _TrainView:
    """``mi-nerf train --view``: the split loaded once, for training and the frustums; the
    callback; the view kept open after training."""

    def __init__(self, args, config):
        check_port(args.view_port)   # before training starts
        self.split = None if args.resume else data.load_split(args.data, "train", background=config.background,
                                                              res=config.res)
        self.view = trainview.TrainView(args.data, args.run, port=args.view_port, share=args.view_share,
                                        split=self.split)

    def train_options(self) -> dict:
        return dict(callback=self.view, **({"split": self.split} if self.split is not None else {}))

    def stay(self) -> None:
        if self.view.viewer is None:
            return
        self.view.finish()
        print(f"mi-nerf train: training done; the view stays at {self.view.url} (Ctrl-C to stop)", flush=True)
        try:
            self.view.viewer.stopped.wait()
        finally:
            self.view.stop()


def train_view(args, config):
    """The --view of ``mi-nerf train`` (None without it)."""
    return _TrainView(args, config) if args.view else None
