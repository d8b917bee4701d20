"""Test scenes made by this project: lego-like models and hard cases, as Mitsuba 3 XML.

``write_all(folder)`` writes ``<name>.xml`` for every scene in ``SCENES`` together with the
sky environment map they share (``sky.exr``); ``scripts/build_scenes.py`` calls it and the
results are committed in ``scenes/``. Every scene is centred in the [-1.5, 1.5]^3 box with
+Z up, as NeRF-synthetic objects are, and renders with Mitsuba's own ``path`` integrator.
Lengths are in scene units (the cameras sit at radius 4).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .images import write_exr
from ..errors import MissingFileError

SCENE_DIR = Path(__file__).resolve().parents[2] / "scenes"
SCENE_BOX = 1.5  # every scene fits in [-SCENE_BOX, SCENE_BOX]^3


def resolve(scene: str) -> Path:
    """Path of a scene given by name (a file in scenes/) or by path to a Mitsuba XML file."""
    p = Path(scene)
    if p.suffix == ".xml" or p.exists():
        if not p.is_file():
            raise MissingFileError(f"scene file {p} does not exist")
        return p
    named = SCENE_DIR / f"{scene}.xml"
    if not named.is_file():
        known = ", ".join(sorted(SCENES))
        raise MissingFileError(f"unknown scene {scene!r}: not a file and not one of {known}")
    return named


# ----------------------------------------------------------------------------- XML pieces

def xml_vector(x) -> str:
    """A vector as Mitsuba's XML writes one: "x, y, z" (6 significant digits)."""
    return ", ".join(f"{float(c):.6g}" for c in x)


class _Builder:
    """Accumulates materials and shapes, then writes one scene file."""

    def __init__(self, max_depth: int = 8):
        self.max_depth = max_depth
        self.bsdfs: list[str] = []
        self.shapes: list[str] = []

    # Materials
    def plastic(self, name, rgb, rough=False):
        if rough:
            body = (f'<bsdf type="roughplastic" id="{name}"><rgb name="diffuse_reflectance" value="{xml_vector(rgb)}"/>'
                    f'<float name="alpha" value="0.15"/></bsdf>')
        else:
            body = (f'<bsdf type="plastic" id="{name}"><rgb name="diffuse_reflectance" value="{xml_vector(rgb)}"/>'
                    f'<float name="int_ior" value="1.49"/></bsdf>')
        self.bsdfs.append(body)

    def bsdf(self, xml: str):
        self.bsdfs.append(xml)

    # Shapes
    def box(self, center, size, mat, angle_z=0.0, angle_y=0.0):
        """Axis-aligned box of full extents ``size`` at ``center``, optionally rotated."""
        rot = ""
        if angle_y:
            rot += f'<rotate y="1" angle="{angle_y:.6g}"/>'
        if angle_z:
            rot += f'<rotate z="1" angle="{angle_z:.6g}"/>'
        self.shapes.append(
            f'<shape type="cube"><transform name="to_world"><scale value="{xml_vector(np.asarray(size) / 2)}"/>'
            f'{rot}<translate value="{xml_vector(center)}"/></transform><ref id="{mat}"/></shape>')

    def cylinder(self, p0, p1, radius, mat, caps=True):
        """Solid cylinder from p0 to p1 (Mitsuba's cylinder is an open tube: add disks)."""
        self.shapes.append(
            f'<shape type="cylinder"><point name="p0" value="{xml_vector(p0)}"/><point name="p1" value="{xml_vector(p1)}"/>'
            f'<float name="radius" value="{radius:.6g}"/><ref id="{mat}"/></shape>')
        if caps:
            axis = np.asarray(p1, float) - np.asarray(p0, float)
            axis /= np.linalg.norm(axis)
            for p, n in ((p1, axis), (p0, -axis)):
                self.disk(p, n, radius, mat)

    def disk(self, center, normal, radius, mat):
        self.shapes.append(
            f'<shape type="disk"><transform name="to_world">{_frame(normal)}'
            f'<scale value="{radius:.6g}"/><translate value="{xml_vector(center)}"/></transform>'
            f'<ref id="{mat}"/></shape>')

    def sphere(self, center, radius, mat):
        self.shapes.append(
            f'<shape type="sphere"><point name="center" value="{xml_vector(center)}"/>'
            f'<float name="radius" value="{radius:.6g}"/><ref id="{mat}"/></shape>')

    def rectangle(self, center, size, normal, mat, angle_z=0.0):
        rot = f'<rotate z="1" angle="{angle_z:.6g}"/>' if angle_z else ""
        self.shapes.append(
            f'<shape type="rectangle"><transform name="to_world"><scale value="{xml_vector((size[0] / 2, size[1] / 2, 1))}"/>'
            f'{_frame(normal)}{rot}<translate value="{xml_vector(center)}"/></transform><ref id="{mat}"/></shape>')

    def xml(self, title: str, place=None) -> str:
        """The scene file; ``place`` = (degrees about X, scale, translation) moves everything:
        the shapes (as one instance), the sky and the camera (turned and moved, not scaled)."""
        rotate, scale, offset = place or (0.0, 1.0, (0.0, 0.0, 0.0))
        turn = f'<rotate x="1" angle="{rotate:.6g}"/>' if rotate else ""
        c, sn = math.cos(math.radians(rotate)), math.sin(math.radians(rotate))
        r = np.array([[1.0, 0.0, 0.0], [0.0, c, -sn], [0.0, sn, c]])   # Mitsuba's rotate about X
        eye, target, up = (r @ v for v in ([3.2, -2.2, 1.6], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]))
        eye, target = eye * scale + offset, target * scale + offset
        lines = [
            '<?xml version="1.0" encoding="utf-8"?>',
            f"<!-- {title}. Generated by mi_nerf/scenes.py (scripts/build_scenes.py); edit the builder, not this file. -->",
            '<scene version="3.0.0">',
            '  <default name="spp" value="64"/>',
            '  <default name="res" value="400"/>',
            f'  <integrator type="path"><integer name="max_depth" value="{self.max_depth}"/>'
            '<boolean name="hide_emitters" value="true"/></integrator>',
            '  <emitter type="envmap"><string name="filename" value="sky.exr"/>'
            f'<transform name="to_world"><rotate x="1" angle="90"/>{turn}</transform></emitter>',
            # A default camera, so that `mitsuba <scene>.xml` renders a preview.
            '  <sensor type="perspective"><float name="fov" value="39.6"/><string name="fov_axis" value="x"/>'
            f'<transform name="to_world"><lookat origin="{xml_vector(eye)}" target="{xml_vector(target)}" up="{xml_vector(up)}"/></transform>'
            '<sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>'
            '<film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>'
            '<string name="pixel_format" value="rgba"/><rfilter type="box"/></film></sensor>',
        ]
        lines += ["  " + b for b in self.bsdfs]
        if place is None:
            lines += ["  " + s for s in self.shapes]
        else:
            lines.append('  <shape type="shapegroup" id="content">')
            lines += ["    " + s for s in self.shapes]
            lines.append("  </shape>")
            lines.append(f'  <shape type="instance"><ref id="content"/><transform name="to_world">{turn}'
                         f'<scale value="{scale:.6g}"/><translate value="{xml_vector(offset)}"/></transform></shape>')
        lines.append("</scene>")
        return "\n".join(lines) + "\n"


def _frame(normal) -> str:
    """Rotation taking +Z to ``normal`` (as XML transform steps)."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    angle = math.degrees(math.acos(np.clip(n[2], -1.0, 1.0)))
    if angle < 1e-6:
        return ""
    axis = np.cross([0.0, 0.0, 1.0], n)
    if np.linalg.norm(axis) < 1e-9:
        axis = np.array([1.0, 0.0, 0.0])
    return f'<rotate value="{xml_vector(axis / np.linalg.norm(axis))}" angle="{angle:.6g}"/>'


# ----------------------------------------------------------------------------- the scenes

PALETTE = {
    "yellow": (0.80, 0.55, 0.02), "black": (0.02, 0.02, 0.02), "grey": (0.30, 0.30, 0.32),
    "lightgrey": (0.60, 0.60, 0.62), "red": (0.60, 0.03, 0.02), "blue": (0.02, 0.12, 0.50),
    "white": (0.80, 0.80, 0.78), "brown": (0.30, 0.14, 0.05), "green": (0.05, 0.35, 0.08),
}


def _palette(b: _Builder, names):
    for n in names:
        b.plastic(n, PALETTE[n])


def _brick(b: _Builder, p, x0, y0, z0, nx, ny, nz, mat, studs=True, h=1.2):
    """A brick of nx x ny studs and nz plates... in stud units; p is the stud pitch."""
    size = np.array([nx * p, ny * p, nz * h * p])
    lo = np.array([x0 * p, y0 * p, z0 * h * p])
    b.box(lo + size / 2, size * 0.995, mat)  # a hair of gap shows the brick seams
    if studs:
        top = lo[2] + size[2]
        for i in range(nx):
            for j in range(ny):
                c = (lo[0] + (i + 0.5) * p, lo[1] + (j + 0.5) * p)
                b.cylinder((c[0], c[1], top), (c[0], c[1], top + 0.2 * p), 0.3 * p, mat, caps=False)
                b.disk((c[0], c[1], top + 0.2 * p), (0, 0, 1), 0.3 * p, mat)


def lego() -> str:
    """A toy bulldozer of bricks with studs: tracks with wheels, body, cab, arm and bucket."""
    return _lego().xml("lego: a toy bulldozer of bricks with studs")


# A scene as users' scenes come: Y-up (a rotation taking +Z to +Y), at its own scale and place.
ODD_PLACE = (-90.0, 0.2, (10.0, 3.0, -2.0))   # (rotation about X in degrees, scale, translation)


def lego_odd() -> str:
    """The lego Y-up, at scale 0.2 and moved to (10, 3, -2), lit by the same sky (turned with
    it): ``mi-nerf dataset`` must frame it as it frames the lego."""
    return _lego().xml("lego_odd: the lego at scale 0.2, at (10, 3, -2), Y-up", place=ODD_PLACE)


def _lego() -> "_Builder":
    b = _Builder(max_depth=8)
    _palette(b, ["yellow", "black", "grey", "lightgrey", "red", "blue"])
    # The cab's windows are tinted plastic, not glass: the benchmark measures the field, and no
    # field here models refraction (the `glass` scene keeps that case, with its own figure).
    b.plastic("window", (0.06, 0.09, 0.12))
    p, h = 0.2, 1.2
    zb = -3.0  # bottom of the tracks, in brick heights (z = zb * h * p)
    for side in (-1, 1):  # tracks: long black bricks, grey wheels outside
        y0 = 2 if side > 0 else -4
        _brick(b, p, -5, y0, zb, 8, 2, 2, "black")
        yw = (y0 + (2 if side > 0 else 0)) * p + side * 0.01
        for k in range(4):
            xw = (-4.5 + 2 * k + 0.5) * p
            zw = (zb + 1.0) * h * p
            b.cylinder((xw, yw, zw), (xw, yw + side * 0.06, zw), 0.8 * p * h, "grey")
            b.cylinder((xw, yw + side * 0.06, zw), (xw, yw + side * 0.08, zw), 0.3 * p, "lightgrey")
    _brick(b, p, -5, -2, zb + 0.5, 8, 4, 1.5, "grey", studs=False)   # chassis between tracks
    _brick(b, p, -5, -3, zb + 2, 8, 6, 1, "yellow")                  # deck plate
    _brick(b, p, -5, -3, zb + 3, 3, 6, 2, "yellow")                  # engine block (rear)
    _brick(b, p, -2, -3, zb + 3, 3, 6, 1, "yellow")                  # body front
    for y in (-2.5, 2.5):                                            # cab pillars
        for x in (-1.8, 0.3):
            b.box((x * p, y * p, (zb + 4 + 1.25) * h * p), (0.5 * p, 0.5 * p, 2.5 * h * p), "yellow")
    b.box((-0.75 * p, 0, (zb + 5.5) * h * p), (2.0 * p, 5.6 * p, 2.0 * h * p * 0.95), "window")
    _brick(b, p, -2, -3, zb + 6.5, 3, 6, 0.5, "red")                 # cab roof
    b.cylinder((-4.2 * p, 1.8 * p, (zb + 5) * h * p), (-4.2 * p, 1.8 * p, (zb + 7.5) * h * p),
               0.18 * p, "grey")                                       # exhaust pipe
    _brick(b, p, -4.5, -1.5, zb + 5, 2, 3, 1, "black")               # engine grille on top
    # Arm: two beams from the body to the bucket, tilted down towards the front.
    for y in (-2.4, 2.4):
        b.box((2.8 * p, y * p, (zb + 3.2) * h * p), (4.6 * p, 0.6 * p, 0.6 * h * p), "yellow", angle_y=20)
    b.cylinder((1.0 * p, -2.8 * p, (zb + 4.0) * h * p), (1.0 * p, 2.8 * p, (zb + 4.0) * h * p),
               0.2 * p, "lightgrey")                                   # arm pivot
    b.cylinder((1.2 * p, -2.0 * p, (zb + 3.3) * h * p), (3.6 * p, -2.0 * p, (zb + 1.8) * h * p),
               0.12 * p, "lightgrey")                                  # hydraulic piston
    b.cylinder((1.2 * p, 2.0 * p, (zb + 3.3) * h * p), (3.6 * p, 2.0 * p, (zb + 1.8) * h * p),
               0.12 * p, "lightgrey")
    # Bucket: back plate, floor, two sides, teeth.
    xb = 5.0
    b.box((xb * p, 0, (zb + 1.2) * h * p), (0.3 * p, 6.4 * p, 2.2 * h * p), "grey", angle_y=-15)
    b.box(((xb + 0.9) * p, 0, (zb + 0.15) * h * p), (2.0 * p, 6.4 * p, 0.25 * h * p), "grey")
    for y in (-3.1, 3.1):
        b.box(((xb + 0.8) * p, y * p, (zb + 0.9) * h * p), (1.8 * p, 0.2 * p, 1.5 * h * p), "grey")
    for k in range(6):
        y = (-2.6 + k * 1.04) * p
        b.box(((xb + 2.0) * p, y, (zb + 0.15) * h * p), (0.4 * p, 0.3 * p, 0.2 * h * p), "lightgrey")
    # Lights on the cab roof front.
    for y in (-2.0, 2.0):
        b.sphere((0.3 * p, y * p, (zb + 7.3) * h * p), 0.25 * p, "blue")
    return b


def ship() -> str:
    """A toy ship: stepped hull, deck, two masts with sails, rigging, on a patch of water."""
    b = _Builder(max_depth=8)
    _palette(b, ["brown", "white", "red", "black", "lightgrey"])
    b.bsdf('<bsdf type="twosided" id="sail"><bsdf type="diffuse"><rgb name="reflectance" value="0.85, 0.82, 0.72"/></bsdf></bsdf>')
    b.bsdf('<bsdf type="roughplastic" id="water"><rgb name="diffuse_reflectance" value="0.02, 0.10, 0.14"/>'
           '<float name="alpha" value="0.08"/></bsdf>')
    zw = -0.55
    b.disk((0, 0, zw), (0, 0, 1), 1.45, "water")
    # Hull: stacked boxes, each wider and longer than the one below, with a pointed bow.
    for k, (length, width) in enumerate([(1.5, 0.30), (1.7, 0.40), (1.85, 0.48)]):
        zc = zw - 0.05 + 0.1 * k + 0.05
        b.box((0, 0, zc), (length, width, 0.1), "brown")
        b.box((length / 2, 0, zc), (width / math.sqrt(2), width / math.sqrt(2), 0.1), "brown", angle_z=45)
    b.box((-0.1, 0, zw + 0.27), (1.9, 0.50, 0.04), "red")            # deck rim
    b.box((-0.1, 0, zw + 0.30), (1.8, 0.44, 0.02), "lightgrey")      # deck
    b.box((-0.7, 0, zw + 0.42), (0.35, 0.36, 0.22), "brown")         # stern cabin
    for mx, height in ((-0.25, 1.55), (0.45, 1.25)):
        top = zw + 0.3 + height
        b.cylinder((mx, 0, zw + 0.3), (mx, 0, top), 0.025, "brown")
        for k, frac in enumerate((0.35, 0.7)):                         # two square sails
            zs = zw + 0.3 + height * frac
            b.cylinder((mx, -0.42 + 0.06 * k, zs + 0.2), (mx, 0.42 - 0.06 * k, zs + 0.2), 0.012, "brown")
            b.rectangle((mx + 0.03, 0, zs), (0.76 - 0.12 * k, 0.38), (1, 0, 0), "sail", angle_z=0)
        b.box((mx, 0, top - 0.06), (0.12, 0.12, 0.05), "brown")        # crow's nest
        # Rigging: thin lines from the mast top to the deck edges.
        for y in (-0.24, 0.24):
            b.cylinder((mx, 0, top - 0.05), (mx - 0.25, y, zw + 0.3), 0.004, "black", caps=False)
    b.cylinder((-0.25, 0, zw + 1.8), (1.1, 0, zw + 0.3), 0.004, "black", caps=False)  # forestay
    b.cylinder((0.85, 0, zw + 0.3), (1.25, 0, zw + 0.45), 0.02, "brown")              # bowsprit
    b.box((0.0, 0, zw + 1.9), (0.18, 0.005, 0.09), "red")                             # flag
    return b.xml("ship: a toy ship on a patch of water")


def thin() -> str:
    """Rods and wires well under a pixel wide at 400x400 (a pixel is ~0.007 units at r=4)."""
    b = _Builder(max_depth=6)
    _palette(b, ["grey", "black", "red"])
    b.box((0, 0, -0.9), (1.2, 1.2, 0.1), "grey")
    for k in range(9):
        x = -0.5 + k * 0.125
        b.cylinder((x, -0.5, -0.85), (x, 0.5, 0.8), 0.0012, "black", caps=False)   # 0.3 px wide
        b.cylinder((-0.5, x, -0.85), (0.5, x, 0.8), 0.0025, "red", caps=False)     # 0.7 px wide
    for k in range(5):
        z = -0.8 + k * 0.35
        b.cylinder((-0.6, -0.6, z), (0.6, 0.6, z), 0.0008, "black", caps=False)    # 0.2 px wide
    return b.xml("thin: rods and wires well under a pixel wide")


def glossy() -> str:
    """Strongly view-dependent specular surfaces: polished metal spheres and a glossy box."""
    b = _Builder(max_depth=8)
    _palette(b, ["grey"])
    b.bsdf('<bsdf type="roughconductor" id="gold"><string name="material" value="Au"/>'
           '<float name="alpha" value="0.04"/></bsdf>')
    b.bsdf('<bsdf type="conductor" id="chrome"><string name="material" value="Cr"/></bsdf>')
    b.bsdf('<bsdf type="plastic" id="lacquer"><rgb name="diffuse_reflectance" value="0.05, 0.05, 0.3"/>'
           '<float name="int_ior" value="1.9"/></bsdf>')
    b.box((0, 0, -0.8), (1.8, 1.8, 0.1), "grey")
    b.sphere((-0.35, -0.3, -0.3), 0.45, "chrome")
    b.sphere((0.45, 0.35, -0.45), 0.3, "gold")
    b.box((0.4, -0.5, -0.45), (0.5, 0.5, 0.6), "lacquer", angle_z=30)
    return b.xml("glossy: strongly view-dependent specular reflections")


def checker() -> str:
    """High-frequency texture: fine checkerboards on a cube and on the floor."""
    b = _Builder(max_depth=6)
    for name, scale, c0, c1 in (("fine", 24, (0.9, 0.9, 0.9), (0.05, 0.05, 0.05)),
                                ("finer", 48, (0.8, 0.2, 0.1), (0.1, 0.3, 0.8))):
        b.bsdf(f'<bsdf type="diffuse" id="{name}"><texture type="checkerboard" name="reflectance">'
               f'<rgb name="color0" value="{xml_vector(c0)}"/><rgb name="color1" value="{xml_vector(c1)}"/>'
               f'<transform name="to_uv"><scale value="{scale}"/></transform></texture></bsdf>')
    b.box((0, 0, -0.85), (2.2, 2.2, 0.1), "finer")
    b.box((0, 0, -0.2), (1.0, 1.0, 1.2), "fine", angle_z=25)
    return b.xml("checker: high-frequency texture")


def tiny() -> str:
    """A small object (about 0.2 units) in an otherwise empty [-1.5, 1.5]^3 box."""
    b = _Builder(max_depth=6)
    _palette(b, ["red", "yellow"])
    b.box((0.0, 0.0, -0.05), (0.16, 0.16, 0.1), "red")
    b.sphere((0.0, 0.0, 0.06), 0.06, "yellow")
    return b.xml("tiny: a small object in a large empty box")


def empty() -> str:
    """Background only: every pixel is transparent."""
    return _Builder(max_depth=1).xml("empty: background only")


def glass() -> str:
    """A refractive dielectric: a glass sphere and a glass cube on a diffuse pedestal."""
    b = _Builder(max_depth=16)
    _palette(b, ["grey", "red"])
    b.bsdf('<bsdf type="dielectric" id="glass"><float name="int_ior" value="1.5"/></bsdf>')
    b.box((0, 0, -0.8), (1.6, 1.6, 0.2), "grey")
    b.box((0.35, 0.35, -0.55), (0.3, 0.3, 0.3), "red")
    b.sphere((-0.25, -0.15, -0.2), 0.5, "glass")
    b.box((0.45, -0.45, -0.4), (0.5, 0.5, 0.6), "glass", angle_z=20)
    return b.xml("glass: a refractive dielectric")


SCENES = {"lego": lego, "ship": ship, "thin": thin, "glossy": glossy, "checker": checker,
          "tiny": tiny, "empty": empty, "glass": glass, "lego_odd": lego_odd}


def sky(width: int = 256, height: int = 128) -> np.ndarray:
    """Equirectangular sky radiance (height, width, 3), float32, in envmap-local axes.

    Mitsuba's envmap is +Y up in its local frame (the scenes rotate it to +Z up): a blue
    zenith fading to a bright horizon, a dim ground, and a sun as a soft lobe of about 6
    degrees, which casts soft shadows.
    """
    v, u = np.meshgrid((np.arange(height) + 0.5) / height, (np.arange(width) + 0.5) / width,
                       indexing="ij")
    theta, phi = v * math.pi, u * 2 * math.pi
    d = np.stack([np.sin(phi) * np.sin(theta), np.cos(theta), -np.cos(phi) * np.sin(theta)], -1)
    up = d[..., 1:2]
    zenith, horizon, ground = np.array([0.25, 0.45, 0.9]), np.array([1.0, 1.0, 1.0]), np.array([0.25, 0.22, 0.2])
    t = np.clip(up, 0, 1) ** 0.5
    rgb = np.where(up > 0, horizon * (1 - t) + zenith * t, ground + (horizon - ground) * np.exp(8 * up))
    sun = np.array([0.45, 0.75, 0.35])
    sun /= np.linalg.norm(sun)
    cosang = d @ sun
    rgb = rgb + np.array([60.0, 55.0, 45.0]) * np.exp((cosang[..., None] - 1) / (1 - math.cos(math.radians(6))))
    return rgb.astype(np.float32)


def write_all(folder: Path = SCENE_DIR) -> list[Path]:
    """Write every scene's XML and the shared ``sky.exr`` into ``folder``; returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = [folder / "sky.exr"]
    write_exr(out[0], sky())
    for name, make in SCENES.items():
        path = folder / f"{name}.xml"
        path.write_text(make())
        out.append(path)
    return out
