"""A trained field relit under lights it never saw, against Mitsuba's render of the real scene
under the same lights (TensoIR's protocol on this project's scenes, issue 44's small check).

    .venv/bin/python scripts/bench_relit.py RUN DATA [--scene lego --res 128 --spp 64 --out OUT]

RUN was trained on DATA (rendered from ``--scene`` by ``mi-nerf dataset``). From four new
cameras (an orbit at 20 degrees elevation, radius 4, azimuths 20, 110, 200, 290; with
``--cameras 8``, the benchmark's, four more at 50 degrees, azimuths 65, 155, 245, 335), under three
lights (a warm point light, a low coloured sun, the dataset's sky turned by 150 degrees), the
field is rendered by the ``nerf`` integrator (``transport="path"``, ``appearance="lit"``,
``--max-depth``, 5) with its learned materials, and the same with them removed (today's baked
``lit``: the photographed colour read as the albedo), and by the camera transport (the
``emissive`` field, which ignores the light). The reference is Mitsuba's path tracer on the
scene's own shapes under the same light. Scores: PSNR and SSIM (sRGB, clipped) on the object
(the reference's alpha > 0.5); the ``albedo`` AOV's PSNR after a per-channel median scale
(TensoIR's) against Mitsuba's ``albedo`` AOV, and the relit image after the same scale (what
a learned light leaves free, TensoIR's relighting score); the mesh ``mi-nerf export`` writes
(coloured by the learned albedo) path traced under the same light; the mean normal error
(degrees) against its ``sh_normal``. Writes OUT/relit.md (the table) and OUT/relit.png (reference | materials |
baked per light, the first camera).
"""
import argparse
import json
import math
import tempfile
from pathlib import Path

import mitsuba as mi
import numpy as np

import mi_nerf  # noqa: F401  (selects the variant)
from mi_nerf.apps import export
from mi_nerf.data import cameras, images, scenes
from mi_nerf.train import rundir

SKY = str(scenes.SCENE_DIR / "sky.exr")
LIGHTS = {
    "warm point light": {"type": "point", "position": [2.5, -2.0, 3.0],
                         "intensity": {"type": "rgb", "value": [60.0, 42.0, 24.0]}},
    "low coloured sun": {"type": "directional", "direction": [-0.8, -0.45, -0.4],
                         "irradiance": {"type": "rgb", "value": [3.2, 1.7, 0.9]}},
    "sky turned 150 degrees": {"type": "envmap", "filename": SKY,
                               "to_world": mi.ScalarTransform4f().rotate([0, 0, 1], 150)
                               @ mi.ScalarTransform4f().rotate([1, 0, 0], 90)},
}


# The benchmark's two more (issue 44: five held-out lights): an area light, and a sunset map
# (``sunset``) unlike the data's sky.
MORE_LIGHTS = {
    "area light": {"type": "rectangle", "to_world": mi.ScalarTransform4f().look_at([0.5, -2.5, 3.5], [0, 0, 0], [0, 0, 1])
                   @ mi.ScalarTransform4f().scale(0.6),
                   "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [45.0, 45.0, 50.0]}}},
    "sunset map": None,   # (written by ``sunset`` into the run's temporary folder)
}


def sunset(folder: Path) -> dict:
    """An envmap emitter of a sunset (64x32, Z up): a warm horizon under a deep blue zenith,
    a sun 8 degrees high (a disc of 4 degrees about the map's column at 60 degrees), the ground
    dark brown."""
    h, w = 32, 64
    theta, phi = np.meshgrid((np.arange(h) + 0.5) / h * np.pi,          # from the zenith
                             (np.arange(w) + 0.5) / w * 2 * np.pi, indexing="ij")
    elev = 0.5 * np.pi - theta
    up = np.clip(elev / (0.5 * np.pi), 0, 1)[..., None]
    sky = (1 - up) * np.array([2.0, 0.9, 0.35]) + up * np.array([0.15, 0.3, 0.9])
    img = np.where(elev[..., None] > 0, sky, np.array([0.08, 0.05, 0.03]))
    d = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
    sun = np.array([np.cos(np.radians(8)) * np.cos(np.radians(60)), np.cos(np.radians(8)) * np.sin(np.radians(60)),
                    np.sin(np.radians(8))])
    img = img + (d @ sun > np.cos(np.radians(4)))[..., None] * np.array([60.0, 35.0, 15.0])
    path = folder / "sunset.exr"
    mi.Bitmap(img.astype(np.float32)).write(str(path))
    # (the map's own frame is Y up: turn it to Z up as the data's sky is)
    return {"type": "envmap", "filename": str(path), "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], 90)}


def baked_copy(ckpt: Path, folder: Path) -> Path:
    """The checkpoint without its materials (the baked ``lit``)."""
    with np.load(ckpt, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("material/")}
    meta = json.loads(str(arrays["meta"]))
    meta.pop("materials", None)
    arrays["meta"] = np.array(json.dumps(meta))
    out = folder / "baked.npz"
    np.savez(out, **arrays)
    return out


def orbit(azimuth: float, elevation: float) -> np.ndarray:
    """(4, 4) a camera-to-world pose at radius 4 looking at the origin (Z up; degrees)."""
    a, e = math.radians(azimuth), math.radians(elevation)
    return cameras.look_at(4 * np.array([math.cos(a) * math.cos(e), math.sin(a) * math.cos(e), math.sin(e)]))


def render(scene: dict, spp: int) -> np.ndarray:
    """The scene's image (H, W, 4), its non-finite pixels (a rare sample of Mitsuba's on an
    exported mesh: one pixel of the ship's 40 000 in one view) set to 0 and counted."""
    img = np.array(mi.render(mi.load_dict({"type": "scene", **scene}), spp=spp), np.float64)
    bad = ~np.all(np.isfinite(img), axis=-1)
    if bad.any():
        print(f"warning: {int(bad.sum())} non-finite pixels set to 0", flush=True)
        img[bad] = 0.0
    return img


def channels(scene: dict, spp: int) -> dict:
    """The film's layers by name (R, G, B, A, then each AOV's), as float64 arrays."""
    loaded = mi.load_dict({"type": "scene", **scene})
    mi.render(loaded, spp=spp)
    return {name: np.array(b, np.float64) for name, b in loaded.sensors()[0].film().bitmap().split()}


def scores(img, ref, mask):
    """PSNR, SSIM (sRGB in [0, 1]) of a linear image on the masked pixels."""
    from skimage.metrics import structural_similarity
    a = np.clip(images.linear_to_srgb(np.maximum(img[..., :3], 0)), 0, 1)
    b = np.clip(images.linear_to_srgb(np.maximum(ref[..., :3], 0)), 0, 1)
    mse = np.mean((a[mask] - b[mask]) ** 2)
    _, ssim_map = structural_similarity(a, b, channel_axis=-1, data_range=1.0, full=True)
    return -10 * math.log10(max(mse, 1e-12)), float(ssim_map[mask].mean()), a


def median_scale(est, ref, mask):
    """(3,) the per-channel median ratio of ``ref`` to ``est`` on the mask (TensoIR's scale)."""
    return np.median(ref[mask] / np.maximum(est[mask], 1e-6), axis=0)


def albedo_psnr(est, ref, mask):
    """PSNR of an albedo after scaling each channel by the median ratio on the mask."""
    scale = median_scale(est, ref, mask)
    return -10 * math.log10(max(np.mean((np.clip(est[mask] * scale, 0, 1) - ref[mask]) ** 2), 1e-12))


def light_correlation(run: Path, data: Path):
    """(over the sphere, over the upper hemisphere) the correlation, by solid angle, of a
    learned map's luminance (RUN/light.xml) with the recorded light's (DATA/light.xml) at the
    map's texel centres; None where either is missing."""
    import drjit as dr
    from mi_nerf.render import envlight
    from mi_nerf.render.srgb import luminance
    if not (run / "light.xml").exists() or not (data / "light.xml").exists():
        return None
    up = envlight.to_world_up(run / "light.xml")
    d = envlight.directions(up)
    lums = []
    for xml in (run / "light.xml", data / "light.xml"):
        emitter = mi.load_file(str(xml)).environment()
        si = dr.zeros(mi.SurfaceInteraction3f, len(d))
        si.wi = -mi.Vector3f(d.T.astype(np.float32))
        e = np.array(emitter.eval(si))
        lums.append(luminance(e))
    w = envlight.solid_angles()
    out = []
    for keep in (np.ones(len(d), bool), d @ up > 0):
        a, b, ww = lums[0][keep], lums[1][keep], w[keep] / w[keep].sum()
        a, b = a - (ww * a).sum(), b - (ww * b).sum()
        out.append(float((ww * a * b).sum() / np.sqrt((ww * a * a).sum() * (ww * b * b).sum())))
    return tuple(out)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run")
    p.add_argument("data")
    p.add_argument("--scene", default="lego")
    p.add_argument("--res", type=int, default=128)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--ref-spp", type=int, default=256)
    p.add_argument("--cameras", type=int, choices=(1, 2, 3, 4, 8), default=4,
                   help="4: the small check's; 8: also four higher (the benchmark's)")
    p.add_argument("--lights", type=int, choices=(3, 5), default=3,
                   help="3: the small check's; 5: also an area light and a sunset map (the benchmark's)")
    p.add_argument("--max-depth", type=int, default=5, help="the field's paths' longest, in vertices")
    p.add_argument("--out", default=None, help="folder of relit.md and relit.png (default: RUN)")
    args = p.parse_args()
    ckpt = rundir.checkpoint_path(args.run)
    out = Path(args.out or args.run)
    angle = json.loads((Path(args.data) / "transforms_test.json").read_text())["camera_angle_x"]
    shapes = mi.load_file(str(scenes.resolve(args.scene))).shapes()
    objects = {f"shape{k}": s for k, s in enumerate(shapes)}
    poses = [orbit(a, e) for e, azimuths in ((20, (20, 110, 200, 290)), (50, (65, 155, 245, 335)))
             for a in azimuths][:args.cameras]
    rows, strip = [], []
    with tempfile.TemporaryDirectory() as tmp:
        lights = dict(LIGHTS)
        if args.lights == 5:
            lights.update({**MORE_LIGHTS, "sunset map": sunset(Path(tmp))})
        baked = baked_copy(ckpt, Path(tmp))
        export.export(ckpt, Path(tmp) / "mesh.ply")   # coloured by the learned albedo
        mesh = {"type": "ply", "filename": str(Path(tmp) / "mesh.ply"), "bsdf": {
            "type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}}
        for k, c2w in enumerate(poses):
            sensor = cameras.perspective_sensor_dict(c2w, args.res, args.res, angle)
            aov = channels({**objects, "sensor": sensor, "integrator": {"type": "aov", "aovs": "a:albedo,n:sh_normal"}},
                           16)
            field_aov = channels({"sensor": sensor, "integrator": {"type": "nerf", "checkpoint": str(ckpt),
                                                                   "aovs": "albedo,normals"}}, 1)
            emissive = render({"sensor": sensor, "integrator": {"type": "nerf", "checkpoint": str(ckpt)}}, 1)
            for name, emitter in lights.items():
                ref = render({**objects, "light": emitter, "sensor": sensor,
                              "integrator": {"type": "path", "max_depth": 8, "hide_emitters": True}}, args.ref_spp)
                mask = ref[..., 3] > 0.5
                row = {"camera": k, "light": name}
                for label, path in (("materials", ckpt), ("baked lit", baked)):
                    img = render({"light": emitter, "sensor": sensor, "integrator": {
                        "type": "nerf", "checkpoint": str(path), "transport": "path", "appearance": "lit",
                        "max_depth": args.max_depth, "jitter": True}}, args.spp)
                    row[label], _, shown = scores(img, ref, mask)
                    if label == "materials":   # and after the albedo's per-channel scale (an unknown light's gauge)
                        scale = median_scale(field_aov["albedo"], aov["a"], ref[..., 3] > 0.5)
                        row["materials scaled"] = scores(img[..., :3] * scale, ref, mask)[0]
                    if k == 0:
                        strip.append(shown)
                row["emissive"] = scores(emissive, ref, mask)[0]
                row["mesh"] = scores(render({"mesh": mesh, "light": emitter, "sensor": sensor, "integrator": {
                    "type": "path", "max_depth": 8, "hide_emitters": True}}, args.spp), ref, mask)[0]
                row["albedo"] = albedo_psnr(field_aov["albedo"], aov["a"], mask)
                n_est, n_ref = field_aov["normals"], aov["n"]
                cos = np.sum(n_est * n_ref, -1) / np.maximum(np.linalg.norm(n_est, axis=-1) * np.linalg.norm(n_ref, axis=-1), 1e-9)
                row["normal_deg"] = float(np.degrees(np.arccos(np.clip(cos[mask], -1, 1))).mean())
                rows.append(row)
                print(row, flush=True)
                if k == 0:
                    strip.insert(len(strip) - 2, np.clip(images.linear_to_srgb(ref[..., :3]), 0, 1))
    write(out, rows, strip, args, list(lights))
    corr = light_correlation(Path(args.run), Path(args.data))
    if corr is not None:
        line = f"learned light against the recorded one: correlation {corr[0]:.3f} (sphere), {corr[1]:.3f} (upper half)"
        with open(out / "relit.md", "a") as f:
            f.write(line + "\n")
        print(line)


def write(out: Path, rows, strip, args, names):
    lines = ["| light | materials (dB) | materials, albedo-scaled (dB) | baked lit (dB) | emissive (dB) | "
             "mesh with the albedo (dB) |", "|---|---|---|---|---|---|"]
    for name in names:
        r = [x for x in rows if x["light"] == name]
        lines.append(f"| {name} | " + " | ".join(f"{np.mean([x[c] for x in r]):.2f}" for c in
                                                   ("materials", "materials scaled", "baked lit", "emissive", "mesh"))
                     + " |")
    lines.append("")
    lines.append(f"albedo after the per-channel median scale: {np.mean([x['albedo'] for x in rows]):.2f} dB; "
                 f"mean normal error {np.mean([x['normal_deg'] for x in rows]):.1f} degrees "
                 f"({args.res}x{args.res}, {args.spp} spp, {args.cameras} cameras)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "relit.md").write_text("\n".join(lines) + "\n")
    images.write_png(out / "relit.png", np.concatenate(strip, axis=1))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
