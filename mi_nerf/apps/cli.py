"""The ``mi-nerf`` command line: dataset, train, eval, render, export, bench and demo.

Every command takes ``--variant`` (default: ``MI_NERF_VARIANT``, else ``llvm_ad_rgb``;
``cuda_ad_rgb`` runs the same code on an NVIDIA GPU). Errors in the input (a bad file,
a bad option) end with one line ``mi-nerf: error: ...`` and exit status 2.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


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


def _number(text):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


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
    _render_parser(sub, fmt)
    _export_parser(sub, fmt)
    _bench_parser(sub, fmt)
    _demo_parser(sub, fmt)
    return p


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


def _render_parser(sub, fmt) -> None:
    """``mi-nerf render``: any scene file."""
    r = sub.add_parser("render", formatter_class=fmt, help="render a scene XML (for example one using the nerf integrator)",
                       description="Render a Mitsuba scene file; OUT's extension picks EXR (linear) or PNG (sRGB).")
    r.add_argument("scene")
    r.add_argument("out")
    r.add_argument("-D", dest="defines", type=_define, action="append", default=[],
                   metavar="KEY=VALUE", help="override a <default> of the scene file")
    r.add_argument("--spp", type=_positive_int, default=None, help="samples per pixel (default: the scene's)")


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
                        "transforms_train.json or transforms.json) to train on, whose run goes into OUT/run")


def _train_parser(sub) -> None:
    """``mi-nerf train``: one option per ``TrainConfig`` setting, whose defaults it shows.

    Every option defaults to None (not given), so that ``cmd_train`` passes on only what
    was given: ``TrainConfig`` alone defines the defaults, and --resume can tell which
    settings the user tried to change.
    """
    from ..fields import ENCODINGS, FIELDS
    from ..train.config import FIELD_DEFAULTS, TrainConfig, describe
    from ..render.volume import STOP_TRANSMITTANCE
    c = TrainConfig()
    t = sub.add_parser("train", help="train a field on a dataset",
                       description="Train a radiance field on DATA/transforms_train.json; write "
                                   "checkpoints, train_log.csv and loss.png into RUN.")
    t.add_argument("data")
    t.add_argument("run")
    t.add_argument("--field", choices=sorted(FIELDS),
                   help=f"hash: hash grid + occupancy grid (fast on a CPU); classic: the report's 8x256 MLP "
                        f"(default: {c.field})")
    t.add_argument("--encoding", choices=ENCODINGS,
                   help=f"input encoding of the classic field (default: {c.encoding})")
    t.add_argument("--res", type=_positive_int, help="train at this width (a whole divisor of the images'); "
                                                     "default: as stored")
    t.add_argument("--samples", type=_positive_int,
                   help=f"bins per ray over [near, far]; with the grid, the march's steps, of which only those in "
                        f"occupied cells are sampled (default: {describe('samples')})")
    t.add_argument("--batch", type=_positive_int,
                   help=f"rays per step (classic), rays of the first steps (hash) (default: {c.batch})")
    t.add_argument("--batch-samples", type=_positive_int,
                   help=f"samples per step; the ray count follows (default: {describe('batch_samples')})")
    t.add_argument("--batch-growth", type=_positive_float,
                   help="samples per step at the end of the budget relative to --batch-samples, grown "
                        f"exponentially over it (default: {describe('batch_growth')}, or for hash "
                        f"{FIELD_DEFAULTS['hash']['growth_per_minute']:g} per minute of a longer --minutes budget)")
    t.add_argument("--lr", type=_positive_float,
                   help=f"Adam learning rate (default: {describe('lr')})")
    t.add_argument("--lr-end", type=_positive_float,
                   help="learning rate at the end of the budget relative to --lr, decayed exponentially "
                        f"(default: {describe('lr_end')})")
    t.add_argument("--distortion", type=float,
                   help="weight of Mip-NeRF 360's distortion loss, which concentrates each ray's weights "
                        f"(with the occupancy grid; default: {describe('distortion')})")
    t.add_argument("--distortion-from", type=float,
                   help="the fraction of the budget from which the distortion loss applies "
                        f"(default: {c.distortion_from})")
    t.add_argument("--stop-transmittance", type=float,
                   help="with the grid, samples behind the point where a ray's transmittance falls below this "
                        f"get no gradient (default: {describe('stop_transmittance')}; rendering stops at "
                        f"{STOP_TRANSMITTANCE:g})")
    t.add_argument("--random-background", action=argparse.BooleanOptionalAction,
                   help=f"train over a random colour per ray where images have alpha (default: "
                        f"{describe('random_background')})")
    t.add_argument("--epochs", type=_positive_float, help="passes over all training pixels")
    t.add_argument("--iters", type=_positive_int, help="training steps (in all, counting those before --resume)")
    t.add_argument("--minutes", type=_positive_float,
                   help="wall-clock budget of this invocation (with none of the three: 3 epochs, as in the report)")
    t.add_argument("--schedule-minutes", type=_positive_float,
                   help="minutes of training the learning rate decays over (default: the run's time so far "
                        "plus --minutes, or --iters steps)")
    t.add_argument("--near", type=float, help="start of the sampling range along rays, in the field's units "
                   "(default: the dataset's near through its frame; 2 for NeRF-synthetic data)")
    t.add_argument("--far", type=float, help="end of the sampling range (default: the dataset's; 6 for NeRF-synthetic)")
    t.add_argument("--seed", type=int, help=f"(default: {c.seed})")
    t.add_argument("--background", type=_rgb, help=f"RGB behind the object (default: {' '.join(map(str, c.background))})")
    t.add_argument("--checkpoint-every", type=_positive_int, help=f"steps between checkpoints (default: {c.checkpoint_every})")
    t.add_argument("--resume", action="store_true",
                   help="continue the run in RUN with its own settings; only --iters, --epochs and --minutes "
                        "may be given with it")
    _train_grid_options(t, c)


def _train_grid_options(t, c) -> None:
    """``mi-nerf train``'s options of the occupancy grid, the scene box and the field."""
    from ..train.config import describe
    t.add_argument("--occupancy", action=argparse.BooleanOptionalAction,
                   help=f"march through an occupancy grid (default: {describe('occupancy')})")
    t.add_argument("--grid-carve", action=argparse.BooleanOptionalAction,
                   help="before training, empty the grid cells that images with alpha show background through "
                        "(default: on)")
    t.add_argument("--grid-resolution", type=_positive_int,
                   help=f"occupancy grid cells per axis (default: {c.grid_resolution})")
    t.add_argument("--exposure", action=argparse.BooleanOptionalAction,
                   help="learn a gain per training image and colour channel, for photos whose exposure and "
                        "white balance vary (default: on for a capture, off for rendered data)")
    t.add_argument("--bound", type=_positive_float,
                   help="half size of the box of the grid and the hash field, in the field's frame, where a "
                        "dataset's aabb is [-1.5, 1.5]^3 (default: the dataset's: 1.5, or for a capture "
                        "1.5 times its aabb_scale, which reaches the room behind the object)")
    t.add_argument("--refine-poses", action=argparse.BooleanOptionalAction,
                   help="learn a correction of every training view's pose with the field (for real poses, "
                        "which are never exact); the refined poses are written into RUN (default: off)")
    t.add_argument("--pose-lr", type=_positive_float,
                   help=f"learning rate of the pose corrections, decayed to --pose-lr-end times it over the budget "
                        f"(default: {c.pose_lr:g})")
    t.add_argument("--pose-lr-end", type=_positive_float,
                   help=f"the pose corrections' learning rate at the end of the budget relative to --pose-lr "
                        f"(default: {c.pose_lr_end:g})")
    t.add_argument("--pose-rotation-penalty", type=float,
                   help=f"weight of the views' mean turn (radians) in the loss, reached at the end of the budget "
                        f"(rising from 0 where the poses start) "
                        f"(default: {c.pose_rotation_penalty:g})")
    t.add_argument("--pose-translation-penalty", type=float,
                   help=f"weight of the views' mean translation (field units) in the loss, rising as the turn's "
                        f"(default: {c.pose_translation_penalty:g})")
    t.add_argument("--pose-from", type=float,
                   help=f"the fraction of the budget before the poses learn (default: {c.pose_from:g})")
    t.add_argument("--field-option", dest="field_options", type=_define, action="append",
                   metavar="KEY=VALUE", help="a field hyper-parameter, e.g. levels=8 or log2_table=17 (hash), "
                                             "width=128 (classic)")


def cmd_bench(args):
    from .bench import run_bench
    configs = [c.strip() for c in args.configs.split(",")] if args.configs else None
    rows = run_bench(args.data, args.out, configs=configs, points=args.points, budget_s=args.budget,
                     views=args.views, eval_res=args.eval_res)
    print(f"{args.out}: {len(rows)} rows -> bench.csv, bench.md, psnr_vs_time.png, psnr_vs_render.png")


def cmd_demo(args):
    from .demo import run_demo
    run_demo(scene=args.scene, res=getattr(args, "res", None), minutes=args.minutes, out=args.out, cache=args.data)


def cmd_dataset(args):
    from ..data import groundtruth, scenes
    spec = groundtruth.DatasetSpec(scene=str(scenes.resolve(args.scene)), res=args.res, train=args.train,
                                   val=args.val, test=args.test, spp=args.spp, test_spp=args.test_spp, seed=args.seed,
                                   exr=args.exr, up=args.up,
                                   framing=None if args.framing == "auto" else args.framing)
    info = groundtruth.render_dataset(args.scene, args.out, spec)
    print(f"{args.out}: {info['rendered']} of {info['views']} views rendered in {info['seconds']:.1f} s")


def cmd_train(args):
    from ..errors import InputError
    from ..train import TrainConfig, train
    given = {k: v for k, v in vars(args).items()
             if v is not None and k not in ("data", "run", "resume", "command", "variant")}
    if "field_options" in given:
        given["field_options"] = {k: _number(v) for k, v in given["field_options"]}
    if args.resume:
        changed = sorted(set(given) - {"iters", "epochs", "minutes"})
        if changed:
            flags = ", ".join("--" + ("field-option" if k == "field_options" else k.replace("_", "-")) for k in changed)
            raise InputError(f"--resume continues {args.run} with its own settings; {flags} cannot change "
                             "(only --iters, --epochs and --minutes can)")
    config = TrainConfig(**given)
    s = train(args.data, args.run, config, resume=args.resume)
    print(f"{args.run}: {s['steps']} steps in {s['seconds']:.1f} s, loss {s['loss']:.5f} "
          f"(training PSNR {s['psnr']:.2f} dB), {s['samples_per_ray']:.1f} samples/ray evaluated, "
          f"{100 * s['occupied']:.1f}% of the grid occupied, {s['param_bytes'] / 2**20:.1f} MiB of "
          f"parameters; checkpoint {s['checkpoint']}")


def cmd_eval(args):
    from .evaluate import evaluate
    m = evaluate(args.run, args.data, split=args.split, views=args.views, res=args.res, samples=args.samples,
                 pose_steps=args.pose_steps)
    print(f"{args.run}: {m['split']} split, {m['views']} views at {m['width']}x{m['height']}: "
          f"PSNR {m['psnr']:.2f} dB, SSIM {m['ssim']:.3f}, {m['seconds_per_view_after_first']:.2f} s per view "
          f"-> {Path(args.run) / 'metrics.json'}")


def cmd_render(args):
    import mitsuba as mi
    import numpy as np
    from ..data import images
    from ..errors import InputError, MissingFileError, scene_message
    path = Path(args.scene)
    if not path.is_file():
        raise MissingFileError(f"scene file {path} does not exist")
    out = Path(args.out)
    if out.suffix.lower() not in (".png", ".exr"):
        raise InputError(f"output {out} must end in .png (sRGB) or .exr (linear)")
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


def cmd_export(args):
    from . import export
    from ..train import rundir
    run = Path(args.run)
    ckpt = run if run.suffix == ".npz" else rundir.checkpoint_path(run)
    info = export.export(ckpt, args.out, res=args.res, threshold=args.threshold)
    detail = (f"{info['vertices']} vertices, {info['faces']} triangles at density {info['threshold']:.3g}"
              if "faces" in info
              else f"{'x'.join(map(str, info['shape']))} voxels of {info['voxel']:.4f}")
    print(f"{args.out}: {detail}; wrote {', '.join(info['files'])}")


COMMANDS = {"dataset": cmd_dataset, "train": cmd_train, "eval": cmd_eval, "render": cmd_render,
            "export": cmd_export, "bench": cmd_bench, "demo": cmd_demo}


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    from ..plugins.variant import use_variant
    from ..errors import UserError, user_cause
    from ..train import TrainingDiverged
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
