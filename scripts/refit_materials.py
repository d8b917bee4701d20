"""Refit a trained run's materials on its own field, leaving the field as it was: what a fresh
``mi-nerf train DATA RUN --materials`` run's last phase does, without its field's run-to-run
noise (the races of docs/benchmarks.md's relit section compare settings this way).

    .venv/bin/python scripts/refit_materials.py RUN DATA OUT [--seconds 108]

RUN was trained on DATA; OUT (which must not exist) gets a copy of RUN whose checkpoint's
materials are fitted anew by ``train.materials.fit`` for ``--seconds`` (a 6-minute run's share,
``materials.SHARE``, is 108 s), under DATA's recorded light or, where it records none, with the
light learned (``OUT/light.exr``, its path recorded in the checkpoint). Where the fit fails, OUT
is removed again.
"""
import argparse
import shutil
import sys
from pathlib import Path

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf import data
from mi_nerf.train import materials, rundir
from mi_nerf.train.loop import load_config

# What the fit writes anew: an earlier fit's learned light, and the relit benchmark's outputs.
STALE = ("light.exr", "light.xml", "relit.md", "relit.png")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run")
    p.add_argument("data")
    p.add_argument("out")
    p.add_argument("--seconds", type=float, default=108.0)
    args = p.parse_args()
    run, out = Path(args.run), Path(args.out)
    if out.exists():
        sys.exit(f"refit_materials: {out} exists (it is not overwritten)")
    config = load_config(run)
    split = data.load_split(args.data, "train", background=config.background, res=config.res)
    shutil.copytree(run, out)
    try:
        for name in STALE:
            (out / name).unlink(missing_ok=True)
        info = materials.fit(rundir.checkpoint_path(out), args.data, split, args.seconds, config.seed)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    under = "the light learned with them" if info["learned_light"] else "the recorded light"
    print(f"{out}: {info['points']} surface points, their light in {info['shading_seconds']:.1f} s, "
          f"{info['steps']} steps of the fit, under {under} ({info['light']})")


if __name__ == "__main__":
    main()
