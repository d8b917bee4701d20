"""A trained field as geometry any Mitsuba integrator can light: a mesh or a volume.

Both start from the density sampled on a lattice of isotropic spacing h over the occupied
part of the crop box (``crop_box``: the data's object box, the field's box, or one given; the
bounding box of the occupancy grid's occupied cells there, one cell of margin; the whole crop
box for a field without a grid), zero in cells the grid marks empty, as rendering treats them.

- ``.ply``: the level set sigma = threshold by marching cubes (scikit-image), triangles
  wound counter-clockwise seen from outside (normals point out of the content), and a
  ``vertex_color`` per vertex: the learned diffuse albedo there, for a run trained with
  ``--materials`` (so the mesh relights as the material it is; its clear coat is left out),
  else the field's colour at the vertex seen head-on (view direction -n: its light baked in),
  converted from the field's sRGB to linear, in [0, 1]. Mitsuba loads it as
  ``<shape type="ply">``; ``<texture type="mesh_attribute" name="reflectance">`` with
  ``vertex_color`` uses the colours as albedo.
- ``.vol``: the density (scene units^-1, clamped so that one voxel absorbs at most
  1 - e^-MAX_VOXEL_DEPTH: delta tracking's cost follows the largest density) as a Mitsuba
  ``gridvolume``, with ``*_albedo.vol`` (the field's linear colour, averaged over four view
  directions, as single-scattering albedo) for a ``heterogeneous`` medium.

Each export also writes ``OUT.ply.xml`` or ``OUT.vol.xml``: a scene that renders the asset on a floor under a sky
and a sun (``path`` for the mesh, ``volpath`` for the volume), ready for ``mi-nerf render``.
Assets and scenes are in the coordinates of the data the field was trained on (the
checkpoint's ``frame``: a field trained on a scene's dataset exports where that scene has its
object, at its scale, with its up axis): mesh vertices are mapped, the volume's grid and the
stage carry the frame's inverse as a ``<matrix>``, densities are per world unit.
"""
from __future__ import annotations

import math
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from ..data import images
from ..data.scenes import xml_vector
from ..train import checkpoint
from ..errors import InputError

FORMATS = (".ply", ".vol")
DEFAULT_RES = {".ply": 256, ".vol": 128}   # lattice points along the longest side
# The mesh's surface, when not given: the density at which two samples of the trained
# step dt make a ray half opaque, sigma dt = ln(2) / 2. A fixed density does not fit every
# field (a field trained with coarse steps is blurrier); measured IoU against the field's
# opacity > 0.5 in docs/benchmarks.md. Without a render record: dt = 4 / 192.
HALF_OPAQUE_SAMPLES = 2.0
MAX_VOXEL_DEPTH = 5.0                      # optical depth of one voxel at the clamped density
_CHUNK = 1 << 18
# Four view directions (a tetrahedron's vertices) to average the colour of a volume over.
_TETRAHEDRON = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float32) / math.sqrt(3.0)


class Lattice:
    """Points lo + h * (i, j, k), i < shape[0], ...: ``points()`` in x-fastest order."""

    def __init__(self, lo, hi, res: int):
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        self.h = float(np.max(hi - lo)) / (res - 1)
        self.shape = tuple(int(n) for n in np.ceil((hi - lo) / self.h - 1e-9).astype(int) + 1)
        self.lo = lo

    def points(self, index=None) -> np.ndarray:
        """(N, 3) float32 positions of the points with flat index ((k * ny) + j) * nx + i
        for point (i, j, k): all of them in that order, or those of ``index``."""
        nx, ny, nz = self.shape
        index = np.arange(nx * ny * nz) if index is None else np.asarray(index)
        ijk = np.stack([index % nx, (index // nx) % ny, index // (nx * ny)], axis=1)
        return (self.lo + self.h * ijk).astype(np.float32)


def occupied_box(grid, crop):
    """(lo, hi) (3,) of the occupied cells that meet the ``crop`` box (lo, hi) in field units,
    plus one cell of margin, within it (a contracted grid's cells by their world corners)."""
    lo_c, hi_c = (np.asarray(v, np.float64) for v in crop)
    if grid is None:
        return lo_c, hi_c
    g = grid.resolution
    occ = np.array(grid.occupied, dtype=bool).reshape(g, g, g)  # [z, y, x]
    cell = 2.0 * grid.extent / g
    idx = np.argwhere(occ)[:, ::-1]  # (x, y, z) cell indices
    a, b = idx * cell - grid.extent, (idx + 1) * cell - grid.extent
    if grid.contract and len(idx):
        a, b = (grid.unwarp(_to_drjit(mi.Point3f, v.astype(np.float32))).numpy().T for v in (a, b))
    meets = np.all(b > lo_c, axis=1) & np.all(a < hi_c, axis=1)
    if not meets.any():
        raise InputError("export: the field's occupancy grid is empty in the crop box: there is nothing to export")
    lo = np.maximum(a[meets].min(0) - cell, lo_c)
    hi = np.minimum(b[meets].max(0) + cell, hi_c)
    return lo, hi


def sample_density(field, grid, lattice: Lattice) -> np.ndarray:
    """Density at the lattice points, (nz, ny, nx) float32; zero in empty cells."""
    pts = lattice.points()
    out = np.empty(len(pts), np.float32)
    with dr.suspend_grad():
        for s in range(0, len(pts), _CHUNK):
            p = pts[s:s + _CHUNK]
            x = _to_drjit(mi.Point3f, p)
            sigma = field.density(x)
            if grid is not None:
                sigma = dr.select(grid.lookup(x), sigma, 0.0)
            out[s:s + len(p)] = np.array(sigma)
    return out.reshape(lattice.shape[::-1])


def _to_drjit(kind, a: np.ndarray):
    """(N, 3) NumPy rows as a Dr.Jit 3-vector type ``kind`` of width N."""
    a = np.asarray(a, np.float32)
    return kind(*(mi.Float(np.ascontiguousarray(a[:, k])) for k in range(3)))


def field_colour(field, x: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The field's colour (N, 3) (sRGB in [0, 1]) at points x (N, 3) seen along unit d (N, 3)."""
    out = np.empty((len(x), 3), np.float32)
    with dr.suspend_grad():
        for s in range(0, len(x), _CHUNK):
            p = x[s:s + _CHUNK]
            _, rgb = field(_to_drjit(mi.Point3f, p), _to_drjit(mi.Vector3f, d[s:s + _CHUNK]))
            out[s:s + len(p)] = np.array(rgb).T
    return out


def crop_box(field, crop=None, box=None):
    """(lo, hi) of the box an export covers: ``crop`` (six numbers, x0 y0 z0 x1 y1 z1 in field
    units); else the object's box where the data has one (``box``, its half size: the
    checkpoint's ``render["box"]``: a capture's mesh is its object, not its room), within the
    field's box (a contracted field's inner box: what its cameras surround, not the world out
    to the horizon)."""
    if crop is None:
        half = field.bound if box is None else min(float(box), field.bound)
        return np.full(3, -half), np.full(3, half)
    crop = np.asarray(crop, np.float64).reshape(-1)
    if crop.shape != (6,) or not np.all(np.isfinite(crop)) or not np.all(crop[3:] > crop[:3]):
        raise InputError(f"export: crop must be six numbers x0 y0 z0 x1 y1 z1 with x1 > x0, y1 > y0, z1 > z0 "
                         f"(got {crop.tolist()})")
    return crop[:3], crop[3:]


def mesh(field, grid, res: int, threshold: float, crop=None, box=None, materials=None):
    """(vertices (V, 3), faces (F, 3), linear vertex colours (V, 3)) of sigma = threshold;
    the colours are the learned albedo where ``materials`` (a ``MaterialField``) is given."""
    from skimage import measure
    lattice = Lattice(*occupied_box(grid, crop_box(field, crop, box)), res)
    sigma = sample_density(field, grid, lattice)
    if not sigma.max() > threshold:
        raise InputError(f"export: threshold {threshold:g} leaves nothing: the field's density reaches at most "
                         f"{float(sigma.max()):.3g} on the lattice; choose a lower threshold")
    # The array is indexed [z, y, x]: transpose so that vertex coordinates come out as (x, y, z).
    # 'ascent': the content has the larger values, so faces wind counter-clockwise seen from outside.
    verts, faces, normals, _ = measure.marching_cubes(np.ascontiguousarray(sigma.transpose(2, 1, 0)), level=threshold,
                                                      spacing=(lattice.h,) * 3, gradient_direction="ascent")
    verts = verts + lattice.lo
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if materials is not None:
        colour = np.concatenate([np.array(materials.albedo(_to_drjit(mi.Point3f, verts[i:i + _CHUNK]))).T
                                 for i in range(0, len(verts), _CHUNK)])
    else:
        colour = images.srgb_to_linear(np.clip(field_colour(field, verts, -n), 0.0, 1.0))
    return verts.astype(np.float32), faces.astype(np.int32), colour.astype(np.float32)


def write_ply(path, verts: np.ndarray, faces: np.ndarray, colour: np.ndarray) -> None:
    """Binary little-endian PLY: float x y z, float red green blue (Mitsuba's vertex_color)."""
    vd = np.empty(len(verts), dtype=[("p", "<f4", (3,)), ("c", "<f4", (3,))])
    vd["p"], vd["c"] = verts, colour
    fd = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    fd["n"], fd["i"] = 3, faces
    header = ("ply\nformat binary_little_endian 1.0\ncomment mi-nerf export\n"
              f"element vertex {len(verts)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property float red\nproperty float green\nproperty float blue\n"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    with images.atomic_path(path) as tmp:
        tmp.write_bytes(header.encode("ascii") + vd.tobytes() + fd.tobytes())


def density_volume(field, grid, res: int, crop=None, box=None):
    """(density (nz, ny, nx), linear albedo (nz, ny, nx, 3), lattice) of the field."""
    lattice = Lattice(*occupied_box(grid, crop_box(field, crop, box)), res)
    sigma = sample_density(field, grid, lattice)
    sigma = np.minimum(sigma, MAX_VOXEL_DEPTH / lattice.h)
    albedo = np.zeros(sigma.shape + (3,), np.float32)
    where = np.flatnonzero(sigma.ravel() > 1e-3 / lattice.h)  # colour only where there is matter
    if len(where):
        x = lattice.points(where)
        rgb = sum(field_colour(field, x, np.broadcast_to(d, x.shape)) for d in _TETRAHEDRON) / len(_TETRAHEDRON)
        albedo.reshape(-1, 3)[where] = images.srgb_to_linear(np.clip(rgb, 0.0, 1.0))
    return sigma, np.clip(albedo, 0.0, 0.99), lattice


def write_vol(path, data: np.ndarray) -> None:
    """A Mitsuba ``gridvolume`` file from (nz, ny, nx[, channels]) float32 data."""
    data = np.ascontiguousarray(data if data.ndim == 4 else data[..., None], np.float32)
    with images.atomic_path(path) as tmp:
        mi.VolumeGrid(data).write(str(tmp))


def export(checkpoint_path, out, res: int | None = None, threshold: float | None = None, crop=None) -> dict:
    """Write ``out`` (.ply or .vol; and for a volume ``*_albedo.vol``) and ``out``.xml, a scene
    that renders it, of the field within ``crop`` (``crop_box``). Returns a summary (files,
    lattice, counts)."""
    out = Path(out)
    if out.suffix not in FORMATS:
        raise InputError(f"export: {out} is neither .ply (mesh) nor .vol (volume)")
    res = DEFAULT_RES[out.suffix] if res is None else int(res)
    if res < 2:
        raise InputError(f"export: res must be at least 2 (got {res})")
    field, meta, grid = checkpoint.load(checkpoint_path)
    frame = checkpoint.frame_of(meta, checkpoint_path)
    render = meta.get("render") or {}
    threshold = default_threshold(render) if threshold is None else float(threshold)
    if not threshold > 0:
        raise InputError(f"export: threshold must be positive (got {threshold})")
    scene = out.with_name(out.name + ".xml")  # lego.ply.xml beside lego.vol.xml
    if out.suffix == ".ply":
        materials = checkpoint.load_materials(checkpoint_path)
        verts, faces, colour = mesh(field, grid, res, threshold, crop, render.get("box"), materials)
        write_ply(out, frame.points_to_world(verts).astype(np.float32), faces, colour)
        images.atomic_write_text(scene, mesh_scene_xml(out.name, verts.min(0), verts.max(0), frame))
        return dict(files=[str(out), str(scene)], vertices=len(verts), faces=len(faces), threshold=threshold,
                    colour="the learned albedo" if materials is not None else "the field's colour")
    sigma, albedo, lattice = density_volume(field, grid, res, crop, render.get("box"))
    albedo_path = out.with_name(out.stem + "_albedo.vol")
    write_vol(out, sigma * frame.scale)  # per world unit: t_field = scale t_world
    write_vol(albedo_path, albedo)
    lo = lattice.lo - 0.5 * lattice.h  # gridvolume values sit at cell centres of [0, 1]^3
    size = np.array(lattice.shape, np.float64) * lattice.h
    images.atomic_write_text(scene, volume_scene_xml(out.name, albedo_path.name, lo, lo + size, frame))
    return dict(files=[str(out), str(albedo_path), str(scene)], shape=list(lattice.shape[::-1]),
                voxel=lattice.h / frame.scale)


def default_threshold(render: dict) -> float:
    """ln(2) / (HALF_OPAQUE_SAMPLES dt) for the step dt = (far - near) / samples of training."""
    dt = (render.get("far", 6.0) - render.get("near", 2.0)) / render.get("samples", 192)
    return math.log(2.0) / (HALF_OPAQUE_SAMPLES * dt)


def _to_data(frame) -> str:
    """The ``<matrix>`` that takes a transform in the field's frame to the data's ('' for
    the identity): Mitsuba applies a transform's elements in order."""
    if frame is None or frame.is_identity:
        return ""
    return f'<matrix value="{" ".join(f"{v:.9g}" for v in frame.inverse.reshape(-1))}"/>'


def _stage(lo, hi, frame=None) -> str:
    """Floor just under the box [lo, hi] (field units; not on a face of the volume's cube),
    sky and sun, a camera looking at the box (a square image of ``$res`` pixels), all placed
    in the data's coordinates by ``frame`` (the field's +Z is the data's up)."""
    centre, radius = 0.5 * (lo + hi), 0.5 * float(np.linalg.norm(hi - lo))
    floor = lo[2] - 1e-3 * radius
    eye = centre + radius * np.array([2.2, -1.6, 1.2])
    sun = np.array([-0.4, 0.6, -1.0])
    up = np.array([0.0, 0.0, 1.0])
    if frame is not None:  # the camera and the sun in the data's coordinates (a camera takes no scale)
        eye, centre_w = frame.points_to_world(eye), frame.points_to_world(centre)
        sun, up = frame.rotation.T @ sun, frame.up
    else:
        centre_w = centre
    return f"""  <emitter type="constant"><rgb name="radiance" value="0.55, 0.62, 0.75"/></emitter>
  <emitter type="directional"><vector name="direction" value="{xml_vector(sun)}"/><rgb name="irradiance" value="2.2, 2.0, 1.8"/></emitter>
  <shape type="rectangle">
    <transform name="to_world"><scale value="{8 * radius:.6g}"/><translate value="{xml_vector((centre[0], centre[1], floor))}"/>{_to_data(frame)}</transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.4, 0.4, 0.42"/></bsdf>
  </shape>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="{xml_vector(eye)}" target="{xml_vector(centre_w)}" up="{xml_vector(up)}"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm"><integer name="width" value="$res"/><integer name="height" value="$res"/>
      <string name="pixel_format" value="rgb"/></film>
  </sensor>"""


def mesh_scene_xml(ply_name: str, lo, hi, frame=None) -> str:
    """The scene of a mesh (in the data's coordinates) whose field-frame box is [lo, hi]."""
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!-- Written by mi-nerf export: the exported mesh on a floor under a sky and a sun, path traced.
     mi-nerf render THIS.xml out.png -->
<scene version="3.0.0">
  <default name="spp" value="64"/>
  <default name="res" value="400"/>
  <integrator type="path"><integer name="max_depth" value="6"/></integrator>
  <shape type="ply">
    <string name="filename" value="{ply_name}"/>
    <bsdf type="diffuse"><texture type="mesh_attribute" name="reflectance"><string name="name" value="vertex_color"/></texture></bsdf>
  </shape>
{_stage(np.asarray(lo), np.asarray(hi), frame)}
</scene>
"""


def volume_scene_xml(vol_name: str, albedo_name: str, lo, hi, frame=None) -> str:
    """The scene of a volume whose grid spans [lo, hi] in the field's frame."""
    size, centre = hi - lo, 0.5 * (lo + hi)
    to_grid = f'<translate value="{xml_vector(lo)}"/>{_to_data(frame)}'
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!-- Written by mi-nerf export: the exported density as a heterogeneous medium in a cube, on a
     floor under a sky and a sun, rendered by volpath. mi-nerf render THIS.xml out.png -->
<scene version="3.0.0">
  <default name="spp" value="64"/>
  <default name="res" value="400"/>
  <integrator type="volpath"><integer name="max_depth" value="32"/></integrator>
  <medium type="heterogeneous" id="nerf">
    <volume type="gridvolume" name="sigma_t"><string name="filename" value="{vol_name}"/>
      <transform name="to_world"><scale value="{xml_vector(size)}"/>{to_grid}</transform></volume>
    <volume type="gridvolume" name="albedo"><string name="filename" value="{albedo_name}"/>
      <transform name="to_world"><scale value="{xml_vector(size)}"/>{to_grid}</transform></volume>
  </medium>
  <shape type="cube">
    <transform name="to_world"><scale value="{xml_vector(0.5 * size)}"/><translate value="{xml_vector(centre)}"/>{_to_data(frame)}</transform>
    <bsdf type="null"/>
    <ref name="interior" id="nerf"/>
  </shape>
{_stage(lo, hi, frame)}
</scene>
"""
