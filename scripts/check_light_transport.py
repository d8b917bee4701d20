"""A trained field in the light transport, checked against references that need no field of a
closed form: the field in a mirror against a direct view, and its shadow against its
exported mesh's.

    .venv/bin/python scripts/check_light_transport.py RUN [--mesh MESH.ply] [--res 200 --spp 16]

- mirror: the field (``transport="path"``) seen in a planar mirror against the same
  transport's direct view from the camera mirrored in the mirror's plane, flipped left to
  right: PSNR (target >= 30 dB).
- shadow: the field standing on a floor under a low sun, seen from above, against the
  exported mesh (``mi-nerf export``'s defaults unless ``--mesh``) in its place under Mitsuba's
  path tracer: the IoU of the shadow masks (floor pixels darker than half the lit floor, the
  object's own pixels left out; target >= 0.9), for the ``emissive`` and the ``lit``
  appearance (their shadow rays are the same; ``lit`` lights the floor without the field's
  own emission).
Prints a markdown table.
"""
import argparse
import tempfile
from pathlib import Path

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.apps import export
from mi_nerf.data import cameras
from mi_nerf.train import metrics, rundir

p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
p.add_argument("run")
p.add_argument("--mesh", default=None, help="the exported mesh (default: exported from RUN into a temporary folder)")
p.add_argument("--res", type=int, default=200)
p.add_argument("--spp", type=int, default=16)
args = p.parse_args()
ckpt = str(rundir.checkpoint_path(args.run))
LIFT = 0.72  # the lego's lowest point is at z = -0.72: stand it on z = 0 (as scenes/nerf_light_transport.xml)


def nerf(**extra):
    return {"type": "nerf", "checkpoint": ckpt, "transport": "path", "jitter": True, **extra}


def render(scene: dict):
    loaded = mi.load_dict({"type": "scene", **scene})
    return np.array(mi.render(loaded, spp=args.spp), np.float64)


def mirror_psnr() -> float:
    """The lego in a mirror at y = -3 (facing +y), seen from y = -1.5, against the direct view
    from the mirrored camera at y = -4.5."""
    up = (0, 0, 1)
    mirror = {"type": "rectangle", "bsdf": {"type": "conductor"},
              "to_world": mi.ScalarTransform4f().translate([0.0, -3.0, 0.0])
              @ mi.ScalarTransform4f().rotate([1, 0, 0], -90) @ mi.ScalarTransform4f().scale(4.0)}
    eye = np.array([0.6, -1.5, 0.8])
    target = eye + np.array([0.0, -1.0, 0.0])
    seen = render({"integrator": nerf(max_depth=2, background=[0, 0, 0]), "mirror": mirror,
                   "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye, target, up), args.res, args.res, 0.9)})
    eye_m = eye + np.array([0.0, 2 * (-3.0 - eye[1]), 0.0])
    direct = render({"integrator": nerf(max_depth=1, background=[0, 0, 0]),
                     "sensor": cameras.perspective_sensor_dict(cameras.look_at(eye_m, eye_m + np.array([0, 1, 0]), up),
                                                               args.res, args.res, 0.9)})
    assert direct[..., :3].max() > 0.2, "the field is in view"
    return metrics.psnr(np.clip(seen[:, ::-1, :3], 0, 1), np.clip(direct[..., :3], 0, 1))


def shadow_iou(mesh: str, appearance: str) -> float:
    """Shadow masks of the field and of its mesh on a floor under a sun 25 degrees high."""
    sun = {"type": "directional", "direction": [-0.9, 0.0, -np.tan(np.radians(25.0)) * 0.9],
           "irradiance": {"type": "rgb", "value": 3.0}}
    floor = {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale(8.0),
             "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}}}
    sensor = cameras.perspective_sensor_dict(cameras.look_at((-1.6, 0.0, 6.0), (-1.6, 0.0, 0.0), (0, 1, 0)),
                                             args.res, args.res, 1.0)
    stage = {"sun": sun, "floor": floor, "sensor": sensor}
    placed = mi.ScalarTransform4f().translate([0.0, 0.0, LIFT])
    field = render({**stage, "integrator": nerf(max_depth=2, appearance=appearance, aovs="opacity",
                                                to_world=placed)})
    shape = {"type": "ply", "filename": mesh, "to_world": placed,
             "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.0}}}
    solid = render({**stage, "mesh": shape, "integrator": {"type": "path", "max_depth": 2}})
    height = render({**stage, "mesh": shape, "integrator": {"type": "aov", "aovs": "p:position"}})[..., -1]
    lit = render({**stage, "integrator": {"type": "path", "max_depth": 2}})[..., :3].mean(-1)
    on_floor = (field[..., -1] < 0.01) & (np.abs(height) < 1e-3)  # neither the field nor the mesh in view
    a = (field[..., :3].mean(-1) < 0.5 * lit) & on_floor
    b = (solid[..., :3].mean(-1) < 0.5 * lit) & on_floor
    assert b.sum() > 100, "the mesh's shadow is in view"
    return float((a & b).sum() / (a | b).sum())


with tempfile.TemporaryDirectory() as tmp:
    mesh = args.mesh
    if mesh is None:
        mesh = str(Path(tmp) / "mesh.ply")
        export.export(ckpt, mesh)
    rows = [("mirror: PSNR against the mirrored camera's view", f"{mirror_psnr():.2f} dB", ">= 30 dB")]
    for appearance in ("emissive", "lit"):
        rows.append((f"shadow ({appearance}): IoU with the exported mesh's", f"{shadow_iou(mesh, appearance):.3f}",
                     ">= 0.9"))
print(f"{args.res}x{args.res}, {args.spp} spp, {args.run}\n\n| check | figure | target |\n|---|---|---|")
for row in rows:
    print("| " + " | ".join(row) + " |")
