"""Training with the live view open (``mi-nerf train --view``): the steps lost against training
alone, and the frames the page gets meanwhile.

    .venv/bin/python scripts/bench_trainview.py DATA OUT [--seconds 60 --share 0.15]

Trains DATA with the defaults for ``--seconds`` of the clock, in turn alone and with the view
(ABBA, in one process after a warm-up run, so that every run finds its kernels compiled). The
view has one stand-in client (``tests/conftest.StandInClient``: viser's client without a
browser; its frames are JPEG-encoded as viser encodes them) whose camera moves along the
default camera path of DATA's training cameras, a new pose every 50 ms, resting for 2 s every
5 s. Prints a markdown table: steps per run, the share lost, frames shown per second (moving
and at rest), their heights.
"""
import argparse
import io
import sys
import threading
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

import mi_nerf  # noqa: E402,F401
from conftest import StandInClient, free_port  # noqa: E402
from mi_nerf import data  # noqa: E402
from mi_nerf.apps import trainview  # noqa: E402
from mi_nerf.apps.liveview import gl_to_opencv  # noqa: E402
from mi_nerf.data import camerapath  # noqa: E402
from mi_nerf.train import TrainConfig, train  # noqa: E402

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("data")
p.add_argument("out")
p.add_argument("--seconds", type=float, default=60.0)
p.add_argument("--share", type=float, default=trainview.SHARE)
args = p.parse_args()
out = Path(args.out)
split = data.load_split(args.data, "train")
path = camerapath.default_path(split, frames=120)


class Client(StandInClient):
    """The stand-in client, its frames JPEG-encoded (viser's cost) and timed."""

    def __init__(self):
        super().__init__()
        self.camera.aspect = 16 / 9
        self.shown = []   # (time, height, moving)
        self.scene.set_background_image = self._background

    def _background(self, image, **kw):
        buf = io.BytesIO()
        iio.imwrite(buf, image, extension=".jpeg", quality=kw.get("jpeg_quality", 90))
        self.shown.append((time.perf_counter(), image.shape[0]))

    def move(self, stop: threading.Event):
        i, t0 = 0, time.perf_counter()
        while not stop.is_set():
            resting = (time.perf_counter() - t0) % 7.0 > 5.0
            if not resting:
                wxyz, position = gl_to_opencv(path.poses[i % len(path)])
                self.camera.wxyz, self.camera.position = wxyz, position
                self.moved(self.camera)
                i += 1
            time.sleep(0.05)


def run(name: str, seconds: float, view: bool) -> dict:
    folder = out / name
    config = TrainConfig(minutes=seconds / 60.0)
    if not view:
        s = train(args.data, folder, config, split=split, progress=False)
        return {"steps": s["steps"]}
    tv = trainview.TrainView(args.data, folder, port=free_port(), share=args.share, split=split)
    client, stop = Client(), threading.Event()
    mover = threading.Thread(target=client.move, args=(stop,), daemon=True)

    def callback(step, trainer):
        tv(step, trainer)
        if step == 1:
            tv.viewer._connect(client)
            mover.start()
    try:
        s = train(args.data, folder, config, split=split, progress=False, callback=callback)
    finally:
        stop.set()
        tv.stop()
    return {"steps": s["steps"], "frames": client.shown, "view_s": tv.view_s}


run("warmup", 15.0, True)
results = {}
for name, view in (("alone-1", False), ("view-1", True), ("view-2", True), ("alone-2", False)):
    results[name] = run(name, args.seconds, view)
    print(name, results[name]["steps"], flush=True)
alone = np.mean([results[k]["steps"] for k in ("alone-1", "alone-2")])
print(f"| run | steps in {args.seconds:.0f} s | lost | frames shown per second | heights | view's time |")
print("|---|---|---|---|---|---|")
for name, r in results.items():
    if "frames" not in r:
        print(f"| {name} | {r['steps']} | | | | |")
        continue
    times = np.array([t for t, _ in r["frames"]])
    heights = sorted({h for _, h in r["frames"]})
    rate = (len(times) - 1) / (times[-1] - times[0]) if len(times) > 1 else 0.0
    print(f"| {name} | {r['steps']} | {100 * (1 - r['steps'] / alone):.1f}% | {rate:.1f} | "
          f"{', '.join(map(str, heights))} | {r['view_s']:.1f} s |")
