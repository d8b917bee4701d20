"""The optimisation loop of `mi-nerf train`, written out: a NeRF trained by Dr.Jit AD.

    .venv/bin/python scripts/train.py DATA OUT.npz [--field hash|classic] [--steps N]

Each step draws a batch of random rays across all training images, renders them through
the field (volume.render_rays: stratified samples, occupancy-grid culling, compositing),
compares with the pixels, and lets Dr.Jit's AD and Adam update the weights. The result
loads in any scene with <integrator type="nerf"><string name="checkpoint" value="OUT.npz"/>.
"""
import argparse

import drjit as dr
import mitsuba as mi
from tqdm import trange

import mi_nerf  # noqa: F401  (selects the variant, registers the integrator)
from mi_nerf import checkpoint, data, train, volume

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("data")
p.add_argument("out")
p.add_argument("--field", default="hash", choices=["hash", "classic"])
p.add_argument("--steps", type=int, default=1000)
args = p.parse_args()

config = train.TrainConfig(field=args.field)                 # the library's defaults for this field
split = data.load_split(args.data, "train")                  # images composited over white
rays = train.RayBatches(split, config.batch)
field, grid = config.new_field(), config.new_grid()          # grid is None for the classic field
opt = mi.ad.Adam(lr=config.lr)
checkpoint.attach(opt, field)                                # the optimiser owns the parameters

for step in (bar := trange(args.steps)):
    if grid is not None and step >= config.grid_warmup and step % config.grid_every == 0:
        grid.update(field.density, seed=step)                # where is there content?
    field.set_params({k: opt[k] for k in field.params})
    o, d, target, seed, background = rays.draw(step)
    out = volume.render_rays(field, o, d, config.near, config.far, config.samples,
                             background, jitter_seed=seed, grid=grid, waves=1)
    loss = dr.mean(dr.square(out.rgb - target), axis=None)
    dr.eval(loss)
    dr.backward(loss, flags=dr.ADFlag.Default | dr.ADFlag.AllowNoGrad)
    opt.step()
    bar.set_postfix(loss=f"{loss.numpy().item():.4f}", samples_per_ray=f"{out.evaluated / config.batch:.0f}")

field.set_params({k: opt[k] for k in field.params})
checkpoint.save(args.out, field, step=args.steps, grid=grid)
print(f"saved {args.out}")
