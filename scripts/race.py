"""Train hash-field configurations side by side, each for the same budget of its own step
time, and score them: a comparison at equal training time that this VM's drifting speed
cannot bias.

    .venv/bin/python scripts/race.py DATA OUT --minutes 2 \\
        "before=stop_transmittance=1e-4,levels=16,max_resolution=1024,hidden=64" "now="

Each argument NAME=SETTINGS is a configuration: the defaults (resolved for the race's
``--minutes``, as ``mi-nerf train --minutes`` resolves them) with SETTINGS, comma-separated
KEY=VALUE pairs of ``TrainConfig`` settings, of hash-field options or of the race's own
options for ablations (``RACE_OPTIONS``: another optimiser, fixed rays per step); values
true, false and none are Python's. The configurations
take turns in blocks of ``--block`` steps; each one's learning-rate schedule and distortion
loss run over its own elapsed step time (as ``--minutes`` does), and it stops when that
reaches the budget. A minute in which the hypervisor steals CPU time slows them alike.
Then every field is saved under OUT/NAME and scored on ``--views`` test views at the
images' size. Prints the share of CPU time stolen meanwhile and a markdown table.
"""
import argparse
import inspect
from dataclasses import asdict
from pathlib import Path

import mitsuba as mi

import mi_nerf  # noqa: F401
from harness import cpu_ticks, steal_percent, take_turns
from mi_nerf import data, train
from mi_nerf.apps import evaluate
from mi_nerf.fields import HashField
from mi_nerf.train import checkpoint, rundir, step
from mi_nerf.train.config import parse_settings

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("data")
p.add_argument("out")
p.add_argument("configs", nargs="+", metavar="NAME=SETTINGS")
p.add_argument("--minutes", type=float, default=2.0)
p.add_argument("--block", type=int, default=32)
p.add_argument("--views", type=int, default=10)
args = p.parse_args()

# Keys that are options of the hash field rather than training settings.
FIELD_OPTIONS = set(inspect.signature(HashField).parameters) - {"bound", "seed"}
# Keys of the race alone, for ablations of choices that are not settings: ``adam=plain``
# (Adam's usual beta_2 0.999 and epsilon 1e-8 instead of Instant-NGP's 0.99 and 1e-15),
# ``adam=masked`` (Instant-NGP's constants, and entries without a gradient in a step keep their
# value and moments: tiny-cuda-nn's sparse updates of the hash table),
# ``weight_decay=W`` (AdamW's decoupled decay of every parameter, Instant-NGP's betas),
# ``network_lr=S`` (the networks' learning rate S times the table's, as TensoRF's 1e-3 against
# 2e-2; the same schedule) and ``rays=N`` (N rays per step, not sized by samples).
RACE_OPTIONS = ("adam", "weight_decay", "network_lr", "rays")


class GroupAdam(mi.ad.Adam):
    """Instant-NGP's Adam, with every parameter but the hash table at ``scale`` times the
    learning rate the schedule sets."""

    def __init__(self, lr, scale, **kwargs):
        super().__init__(lr, **kwargs)
        self.scale = scale

    def set_learning_rate(self, value=None, /, **kwargs):
        super().set_learning_rate(value, **kwargs)
        if isinstance(value, float):
            super().set_learning_rate({k: value * self.scale for k in self.state if k != "grid"})


def parse(text):
    """(name, settings text, ``TrainConfig``, race options) of one NAME=SETTINGS argument.
    The defaults are resolved for the race's budget, as ``--minutes`` resolves them."""
    name, _, settings = text.partition("=")
    given, options, race = {"minutes": args.minutes}, {}, {}
    for key, v in parse_settings(settings).items():
        (race if key in RACE_OPTIONS else options if key in FIELD_OPTIONS else given)[key] = v
    config = train.TrainConfig(field="hash", field_options=options, **given)
    if "rays" in race:
        config.batch, config.batch_samples = int(race["rays"]), None
    return name, settings, config, race


def trainer(config, race, split):
    """A ``train.Trainer`` of ``config``, with the optimiser the race options ask for."""
    if not {"adam", "weight_decay", "network_lr"} & set(race):
        return train.Trainer(config, split)
    field = config.new_field(split)
    if "network_lr" in race:
        opt = GroupAdam(config.lr, race["network_lr"], **step.HASH_ADAM)
    elif "weight_decay" in race:
        opt = mi.ad.AdamW(lr=config.lr, weight_decay=race["weight_decay"], **step.HASH_ADAM)
    elif race["adam"] == "plain":
        opt = mi.ad.Adam(lr=config.lr)
    elif race["adam"] == "masked":
        opt = mi.ad.Adam(lr=config.lr, mask_updates=True, **step.HASH_ADAM)
    else:
        raise SystemExit(f"race: adam={race['adam']} is not known (plain, masked)")
    checkpoint.attach(opt, field)
    return train.Trainer(config, split, field=field, optimizer=opt)


entries = [parse(text) for text in args.configs]
for name, *_ in entries:
    if rundir.holds_run(Path(args.out) / name):
        raise SystemExit(f"race: {Path(args.out) / name} already holds a run; choose another OUT")
split = data.load_split(args.data, "train")
racers = [dict(name=name, settings=settings, config=config, trainer=trainer(config, race, split))
          for name, settings, config, race in entries]
ticks0 = cpu_ticks()
counts = take_turns([r["trainer"].step for r in racers], 60.0 * args.minutes, args.block)
print(f"steal: {steal_percent(ticks0, cpu_ticks()):.0f}% of the CPU time while training")
print("\n| config | settings | steps | test PSNR | SSIM |\n|---|---|---|---|---|")
for r, steps in zip(racers, counts):
    run = Path(args.out) / r["name"]
    run.mkdir(parents=True, exist_ok=True)
    rundir.write_config(run, asdict(r["config"]))
    r["trainer"].save(rundir.checkpoint_path(run), steps)
    m = evaluate.evaluate(run, args.data, "test", views=args.views, progress=False)
    print(f"| {r['name']} | {r['settings'] or 'the defaults'} | {steps} | {m['psnr']:.2f} | "
          f"{m['ssim']:.3f} |", flush=True)
