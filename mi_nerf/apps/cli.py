"""The ``mi-nerf`` command line: dataset, train, eval, render (an image, or a video along a camera path),
export, bench, demo, poses and view.

Every command takes ``--variant`` (default: ``MI_NERF_VARIANT``, else ``llvm_ad_rgb``;
``cuda_ad_rgb`` runs the same code on an NVIDIA GPU). Errors in the input (a bad file,
a bad option) end with one line ``mi-nerf: error: ...`` and exit status 2.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path


from . import cli_render, export, poses
from .bench import run_bench
from .demo import run_demo
from .evaluate import evaluate
from ..data import colmap, groundtruth, scenes, sfm
from ..errors import InputError, UserError, user_cause
from ..plugins.variant import use_variant
from ..train import TrainingDiverged, rundir, train
from ..train.config import TrainConfig, help_text, parse_value
from ..train.metrics import mse_to_psnr


def _positive_int(text):
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _count(text):
    v = int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {v}")
    return v


def _positive_float(text):
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {v}")
    return v


def _rgb(text):
    parts = [float(p) for p in text.replace(",", " ").split()]
    if len(parts) == 1:
        parts *= 3
    if len(parts) != 3 or not all(0.0 <= p <= 1.0 for p in parts):
        raise argparse.ArgumentTypeError(f"expected one or three values in [0, 1], got {text!r}")
    return tuple(parts)


def _seconds_list(text):
    try:
        values = [float(p) for p in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated seconds, got {text!r}") from None
    if not values or not all(v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive seconds, got {text!r}")
    return values


def _define(text):
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected key=value, got {text!r}")
    k, v = text.split("=", 1)
    return k.strip(), v.strip()


# How ``mi-nerf train`` reads a setting's value (``config.setting``'s ``parse``).
PARSERS = {"int": int, "float": float, "positive_int": _positive_int, "positive_float": _positive_float,
           "rgb": _rgb}


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = argparse.ArgumentParser(prog="mi-nerf", formatter_class=fmt,
                                description="Neural radiance fields as a Mitsuba 3 integrator.")
    p.add_argument("--variant", default=None,
                   help="Mitsuba variant: llvm_ad_rgb (CPU) or cuda_ad_rgb (GPU); "
                        "default: $MI_NERF_VARIANT, else llvm_ad_rgb")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    _dataset_parser(sub, fmt)
    _train_parser(sub)
    _eval_parser(sub, fmt)
    cli_render.render_parser(sub, fmt, _define, _positive_int)
    _export_parser(sub, fmt)
    _bench_parser(sub, fmt)
    _demo_parser(sub, fmt)
    _poses_parser(sub, fmt)
    cli_render.view_parser(sub, fmt, _positive_int, _positive_float)
    return p


def _poses_parser(sub, fmt) -> None:
    """``mi-nerf poses``: structure from motion."""
    x = sub.add_parser("poses", formatter_class=fmt, help="poses of photos or a video by structure from motion",
                       description="Recover the camera poses of PHOTOS (a folder of images, or a video) with "
                                   "COLMAP's structure from motion (pycolmap, in this process): OUT gets images/, "
                                   "the COLMAP model in sparse/0 and a transforms.json that train, eval and demo "
                                   "--data read.")
    x.add_argument("photos", help="a folder of images (.jpg, .png) or a video file")
    x.add_argument("out", help="a new folder for the capture")
    x.add_argument("--camera-model", default="OPENCV", choices=list(colmap.CAMERA_MODELS),
                   help="COLMAP's camera model, one shared by every image")
    x.add_argument("--matcher", default="auto", choices=list(sfm.MATCHERS),
                   help="image pairs to match: auto is exhaustive for photos, sequential for a video")
    x.add_argument("--max-size", type=_positive_int, default=1000,
                   help="the longer side, pixels, images are resized to for feature extraction")
    x.add_argument("--frames", type=_positive_int, default=100, help="frames sampled from a video")


def _dataset_parser(sub, fmt) -> None:
    """``mi-nerf dataset``: rendering ground truth."""
    d = sub.add_parser("dataset", formatter_class=fmt, help="render a ground-truth dataset with Mitsuba",
                       description="Render SCENE (a name from scenes/ or a Mitsuba XML file) from random "
                                   "hemisphere cameras (train, val) and an orbit (test) into OUT, in the "
                                   "NeRF-synthetic layout.")
    d.add_argument("scene")
    d.add_argument("out")
    d.add_argument("--res", type=_positive_int, default=400, help="image width and height (pixels)")
    d.add_argument("--train", type=_count, default=100, help="training views")
    d.add_argument("--val", type=_count, default=100, help="validation views")
    d.add_argument("--test", type=_count, default=200, help="test views (orbit at 30 degrees)")
    d.add_argument("--spp", type=_positive_int, default=256, help="path-tracing samples per pixel")
    d.add_argument("--test-spp", type=_positive_int, default=None,
                   help="samples per pixel of the test split, to score against cleaner ground truth (default: --spp)")
    d.add_argument("--seed", type=int, default=0, help="seed of the camera poses and the renders")
    d.add_argument("--exr", action="store_true", help="also write linear EXR images")
    d.add_argument("--up", default=None,
                   help="the scene's up axis: +x, -x, +y, -y, +z, -z or 'x,y,z' (default: its sensor's up, "
                        "snapped to the nearest axis; +z without a sensor)")
    d.add_argument("--framing", choices=["auto", "fit", "standard"], default="auto",
                   help="fit: cameras about the scene's bounding box, at a distance that shows all of it; "
                        "standard: the scene's coordinates as they are (box [-1.5, 1.5]^3, cameras at radius 4 "
                        "about the origin); auto: standard for a scene inside that box around the origin, "
                        "else fit")


def _eval_parser(sub, fmt) -> None:
    """``mi-nerf eval``: scoring a split through the integrator."""
    e = sub.add_parser("eval", formatter_class=fmt, help="render a split through the nerf integrator and score it",
                       description="Render every view of DATA's split through the nerf integrator with RUN's "
                                   "checkpoint; write RUN/metrics.json and side-by-side images.")
    e.add_argument("run")
    e.add_argument("data")
    e.add_argument("--split", default="test", choices=["train", "val", "test"])
    e.add_argument("--views", type=_positive_int, default=None, help="only the first N views")
    e.add_argument("--res", type=_positive_int, default=None, help="evaluate at this width")
    e.add_argument("--samples", type=_positive_int, default=None, help="samples per ray (default: training's)")
    e.add_argument("--pose-steps", type=_count, default=None,
                   help="for a run trained with --refine-poses: steps of test-time refinement of each held-out "
                        "view's pose against the trained field before it is scored (default: 200; 0: the given "
                        "poses, aligned to the refined training poses)")


def _export_parser(sub, fmt) -> None:
    """``mi-nerf export``: a mesh or a volume."""
    x = sub.add_parser("export", formatter_class=fmt, help="the trained field as a mesh (.ply) or a volume (.vol)",
                       description="Export RUN's field: OUT.ply, the surface where the density crosses "
                                   "--threshold (marching cubes, vertex colours from the field), or OUT.vol, "
                                   "the density as a Mitsuba gridvolume (plus OUT_albedo.vol); either way also "
                                   "OUT.ply.xml or OUT.vol.xml, a scene that renders it (mi-nerf render OUT.ply.xml out.png).")
    x.add_argument("run", help="a training run folder (holding checkpoint.npz) or a checkpoint file")
    x.add_argument("out", help="OUT.ply or OUT.vol")
    x.add_argument("--res", type=_positive_int, default=None,
                   help="lattice points along the longest side of the occupied box (default: 256 for .ply, "
                        "128 for .vol)")
    x.add_argument("--threshold", type=_positive_float, default=None,
                   help="density of the mesh's surface, per scene unit (default: ln(2) / (2 dt), dt the trained "
                        "step (far - near) / samples: 22 for the hash field's defaults)")
    x.add_argument("--crop", type=float, nargs=6, default=None, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="export only the box [X0, X1] x [Y0, Y1] x [Z0, Z1] of the field's frame (default: the "
                        "data's object box where it has one, e.g. Instant-NGP's unit cube, else the field's box; for "
                        "a contracted field, its inner box, not the world to the horizon)")


def _bench_parser(sub, fmt) -> None:
    """``mi-nerf bench``: speed against error."""
    b = sub.add_parser("bench", formatter_class=fmt, help="speed against error of several configurations",
                       description="Train each configuration under the same wall-clock budget, evaluate the "
                                   "test split at time points along the way, and write bench.csv, bench.md "
                                   "and two plots into OUT.")
    b.add_argument("data")
    b.add_argument("out")
    b.add_argument("--configs", default=None,
                   help="comma-separated: classic, classic-noenc, hash, hash-nogrid, hash-s64, hash-s128, "
                        "hash-s192 (default: all)")
    b.add_argument("--points", type=_seconds_list, default="15,30,60,120,300,600",
                   help="evaluation times, seconds of training")
    b.add_argument("--budget", type=_positive_float, default=None, help="seconds of training per configuration "
                   "(default: the last point)")
    b.add_argument("--views", type=_positive_int, default=3, help="test views per evaluation")
    b.add_argument("--eval-res", type=_positive_int, default=100, help="evaluation width (a divisor of the images')")


def _demo_parser(sub, fmt) -> None:
    """``mi-nerf demo``: the main job."""
    m = sub.add_parser("demo", formatter_class=fmt, help="the main job: dataset, training, report",
                       description="Render the scene's dataset (or reuse it), train the hash field for a few "
                                   "minutes, evaluate it and write a report folder with pictures.")
    m.add_argument("--scene", default="lego", help="a scene name from scenes/ or a Mitsuba XML file")
    m.add_argument("--res", type=_positive_int, default=argparse.SUPPRESS,
                   help="image width and height of the rendered dataset (default 200); of given data, the width "
                        "to train at (default: as stored)")
    m.add_argument("--minutes", type=_positive_float, default=4.0, help="training budget")
    m.add_argument("--out", default="report", help="report folder")
    m.add_argument("--data", default="data",
                   help="folder that caches datasets and runs; or a dataset or a capture (a folder with "
                        "transforms_train.json or transforms.json, or a COLMAP model) to train on, whose run goes "
                        "into OUT/run; or photos or a video without poses, posed first by mi-nerf poses into "
                        "OUT/capture")


def _train_parser(sub) -> None:
    """``mi-nerf train``: one option per ``TrainConfig`` setting that has a ``help``, made from
    that field's documentation (``config.setting``), whose defaults it shows.

    Every option defaults to None (not given), so that ``cmd_train`` passes on only what
    was given: ``TrainConfig`` alone defines the defaults, and --resume can tell which
    settings the user tried to change.
    """
    t = sub.add_parser("train", help="train a field on a dataset",
                       description="Train a radiance field on DATA/transforms_train.json; write "
                                   "checkpoints, train_log.csv and loss.png into RUN.")
    t.add_argument("data")
    t.add_argument("run")
    for setting in fields(TrainConfig):
        if setting.metadata.get("help") is None:
            continue
        parse = setting.metadata["parse"]
        option = dict(dest=setting.name, help=help_text(setting).replace("%", "%%"))
        if parse == "flag":
            option["action"] = argparse.BooleanOptionalAction
        elif parse == "key_value":
            option.update(type=_define, action="append", metavar=setting.metadata["metavar"])
        elif parse is None:
            option["choices"] = setting.metadata["choices"]
        else:
            option["type"] = PARSERS[parse]
        t.add_argument(setting.metadata.get("flag") or "--" + setting.name.replace("_", "-"), **option)
    t.add_argument("--resume", action="store_true",
                   help="continue the run in RUN with its own settings; only --iters, --epochs and --minutes "
                        "may be given with it")
    cli_render.train_view_arguments(t, _positive_int)


def cmd_bench(args):
    configs = [c.strip() for c in args.configs.split(",")] if args.configs else None
    rows = run_bench(args.data, args.out, configs=configs, points=args.points, budget_s=args.budget,
                     views=args.views, eval_res=args.eval_res)
    print(f"{args.out}: {len(rows)} rows -> bench.csv, bench.md, psnr_vs_time.png, psnr_vs_render.png")


def cmd_demo(args):
    run_demo(scene=args.scene, res=getattr(args, "res", None), minutes=args.minutes, out=args.out, cache=args.data)


def cmd_dataset(args):
    spec = groundtruth.DatasetSpec(scene=str(scenes.resolve(args.scene)), res=args.res, train=args.train,
                                   val=args.val, test=args.test, spp=args.spp, test_spp=args.test_spp, seed=args.seed,
                                   exr=args.exr, up=args.up,
                                   framing=None if args.framing == "auto" else args.framing)
    info = groundtruth.render_dataset(args.scene, args.out, spec)
    print(f"{args.out}: {info['rendered']} of {info['views']} views rendered in {info['seconds']:.1f} s")


def cmd_train(args):
    given = {k: v for k, v in vars(args).items()
             if v is not None and k not in ("data", "run", "resume", "command", "variant", *cli_render.VIEW_OPTIONS)}
    if "field_options" in given:
        given["field_options"] = {k: parse_value(v) for k, v in given["field_options"]}
    if args.resume:
        changed = sorted(set(given) - {"iters", "epochs", "minutes"})
        if changed:
            flags = ", ".join("--" + ("field-option" if k == "field_options" else k.replace("_", "-")) for k in changed)
            raise InputError(f"--resume continues {args.run} with its own settings; {flags} cannot change "
                             "(only --iters, --epochs and --minutes can)")
    config = TrainConfig(**given)
    view = cli_render.train_view(args, config)
    s = train(args.data, args.run, config, resume=args.resume, **view.train_options() if view else {})
    print(f"{args.run}: {s['steps']} steps in {s['seconds']:.1f} s, loss {s['loss']:.5f} "
          f"(training PSNR {s['psnr']:.2f} dB), {s['samples_per_ray']:.1f} samples/ray evaluated, "
          f"{100 * s['occupied']:.1f}% of the grid occupied, {s['param_bytes'] / 2**20:.1f} MiB of "
          f"parameters; checkpoint {s['checkpoint']}")
    if s.get("materials"):
        m = s["materials"]
        under = f"the light learned with them, {m['light']}" if m.get("learned_light") else m["light"]
        print(f"{args.run}: materials fitted under {under}: {m['points']} surface points, their light in "
              f"{m['shading_seconds']:.1f} s, {m['steps']} steps (PSNR {mse_to_psnr(m['loss']):.2f} dB on them)")
    if view:
        view.stay()


def cmd_eval(args):
    m = evaluate(args.run, args.data, split=args.split, views=args.views, res=args.res, samples=args.samples,
                 pose_steps=args.pose_steps)
    print(f"{args.run}: {m['split']} split, {m['views']} views at {m['width']}x{m['height']}: "
          f"PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.3f}, {m['seconds_per_view_after_first']:.2f} s per view"
          + (f"; at each frame's own exposure {m['psnr_own_exposure']:.2f} dB" if "psnr_own_exposure" in m else "")
          + f" -> {Path(args.run) / 'metrics.json'}")


def cmd_export(args):
    run = Path(args.run)
    ckpt = run if run.suffix == ".npz" else rundir.checkpoint_path(run)
    info = export.export(ckpt, args.out, res=args.res, threshold=args.threshold, crop=args.crop)
    detail = (f"{info['vertices']} vertices, {info['faces']} triangles at density {info['threshold']:.3g}, "
              f"coloured by {info['colour']}"
              if "faces" in info
              else f"{'x'.join(map(str, info['shape']))} voxels of {info['voxel']:.4f}")
    print(f"{args.out}: {detail}; wrote {', '.join(info['files'])}")


def cmd_poses(args):
    s = poses.run_poses(args.photos, args.out, camera_model=args.camera_model, matcher=args.matcher,
                        max_size=args.max_size, frames=args.frames)
    times = ", ".join(f"{k} {v:.1f} s" for k, v in s["seconds"].items())
    print(f"{args.out}: {s['registered']} of {s['images']} images registered, {s['points']} points, mean "
          f"reprojection error {s['reprojection_error']:.2f} px ({s['matcher']} matching; {times})")


COMMANDS = {"dataset": cmd_dataset, "train": cmd_train, "eval": cmd_eval, "render": cli_render.cmd_render,
            "export": cmd_export, "bench": cmd_bench, "demo": cmd_demo, "poses": cmd_poses,
            "view": cli_render.cmd_view}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        use_variant(args.variant)
        COMMANDS[args.command](args)
    except (UserError, TrainingDiverged) as e:  # anything else is a bug: keep its traceback
        print(f"mi-nerf: error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a user error raised inside Mitsuba or Dr.Jit (mi.render's custom op)
        if user_cause(e) is None:
            raise
        print(f"mi-nerf: error: {user_cause(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mi-nerf: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
