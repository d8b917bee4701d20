"""The optimisation loop of `mi-nerf train`, written out: a NeRF trained by Dr.Jit AD.

    .venv/bin/python scripts/train.py DATA OUT.npz [--field hash|classic] [--steps N]
                                      [--field-option KEY=VALUE ...]

Each step (``train.Trainer.step``, the same step `mi-nerf train` takes) draws random rays
across all training images, marches them through the occupancy grid (hash field), renders
them through the field, compares with the pixels, and lets Dr.Jit's AD and Adam update the
weights, at a learning rate that decays over the N steps. The result loads in any scene
with <integrator type="nerf"><string name="checkpoint" value="OUT.npz"/></integrator>,
which then renders as it was trained (samples, near, far, background).
"""
import argparse

import drjit as dr
from tqdm import trange

import mi_nerf  # noqa: F401  (selects the variant, registers the integrator)
from mi_nerf import data, train
from mi_nerf.train.config import parse_value

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("data")
p.add_argument("out")
p.add_argument("--field", default="hash", choices=["hash", "classic"])
p.add_argument("--steps", type=int, default=1000)
p.add_argument("--field-option", action="append", default=[], metavar="KEY=VALUE")
args = p.parse_args()

options = {k: parse_value(v) for k, v in (o.split("=", 1) for o in args.field_option)}
config = train.TrainConfig(field=args.field, field_options=options, iters=args.steps)  # the library's defaults
split = data.load_split(args.data, "train", background=config.background)            # images over white
trainer = train.Trainer(config, split)        # a fresh field, Adam owning its parameters, the grid (hash)

for step in (bar := trange(args.steps)):
    r = trainer.step(step, progress=step / args.steps)                  # one Adam step on a batch of rays
    bar.set_postfix(loss=f"{r.loss:.4f}", rays=r.rays, samples_per_ray=f"{r.evaluated / r.rays:.0f}")

trainer.save(args.out, step=args.steps)
dr.sync_thread()
print(f"saved {args.out}")
