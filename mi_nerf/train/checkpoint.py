"""Checkpoints: a field, and optionally its optimiser state, in one NumPy ``.npz`` file.

The file is a zip of ``.npy`` arrays that loads with ``allow_pickle=False``:

    format               "mi-nerf-checkpoint/1"
    meta                 JSON: {"kind", "config", "step", "info", "occupancy", "render", "frame"};
                         "render" holds samples, near, far and background of training and
                         box (the half size of the data's object box, field units, or null:
                         exports crop to it), "frame" the map from the data's coordinates to the field's
                         (``frame.Frame.to_json``; absent: the identity)
    param/<name>         float32 parameter arrays of the field
    extra/<name>         other trained arrays (optional): extra/exposure, per-image log-gains
    adam/<name>/m, /v    Adam's moment estimates (optional), adam/<name>/t its step count
    occupancy/estimate   the occupancy grid's density estimates and which cells a training
    occupancy/seen       camera sees (optional; the grid's settings are meta["occupancy"])
    occupancy/updates    how many updates the grid has had (optional)
    material/<name>      the material field's parameters (optional: ``save_materials``; its
                         settings and how it was fitted are meta["materials"])

Writes are atomic (temporary file, then rename), so a crash never leaves a torn file.
"""
from __future__ import annotations

import json
import zipfile
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np

from .config import LEGACY_OPTIONS
from ..fields import make_field
from ..fields.material import MaterialField
from ..data.frame import Frame
from ..data.images import atomic_path
from ..render.occupancy import OccupancyGrid
from ..errors import InputError, MissingFileError

FORMAT = "mi-nerf-checkpoint/1"


def save(path, field, step: int = 0, optimizer=None, info: dict | None = None, grid=None,
         render: dict | None = None, frame=None, extra=()) -> None:
    """Write a checkpoint; ``render``: how to render the field (samples, near, far,
    background), the defaults of the ``nerf`` integrator for it; ``frame``: the
    ``frame.Frame`` of the data it was trained on (None: the identity); ``extra``: names of
    the optimiser's other parameters to keep with their moments (the exposures)."""
    meta = {"kind": field.kind, "config": field.config(), "step": int(step), "info": info or {},
            "render": render or {}, "frame": frame.to_json() if frame is not None else None,
            "occupancy": grid.config() if grid is not None else None}
    arrays = {"format": np.array(FORMAT), "meta": np.array(json.dumps(meta))}
    if grid is not None:
        for key, value in grid.arrays().items():
            arrays[f"occupancy/{key}"] = value
    for name, value in field.params.items():
        arrays[f"param/{name}"] = value.numpy()
    for name in extra:
        arrays[f"extra/{name}"] = optimizer[name].numpy()
    if optimizer is not None:
        for name in [*field.params, *extra]:
            t, m, v = adam_moments(optimizer, name)
            arrays[f"adam/{name}/t"] = np.array(int(np.asarray(t.numpy()).reshape(-1)[0]))
            arrays[f"adam/{name}/m"] = m.numpy()
            arrays[f"adam/{name}/v"] = v.numpy()
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def read(path) -> tuple:
    """(meta dict, dict of numpy arrays) of a checkpoint file, with errors naming it."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"checkpoint {path} is a folder, not a checkpoint file (a run's is "
                         f"{path / 'checkpoint.npz'})")
    if not path.is_file():
        raise MissingFileError(f"checkpoint {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as e:
        raise InputError(f"checkpoint {path} is corrupt or truncated ({e})") from None
    if "format" not in arrays or str(arrays["format"]) != FORMAT or "meta" not in arrays:
        raise InputError(f"{path} is not a mi-nerf checkpoint ({FORMAT})")
    try:
        meta = json.loads(str(arrays["meta"]))
    except ValueError:
        raise InputError(f"checkpoint {path} has unreadable metadata") from None
    return meta, arrays


def load(path, kind: str | None = None, optimizer=None):
    """Load the field of a checkpoint; returns (field, meta, occupancy grid or None).

    ``kind``: the field type the caller expects (an error names the file when it differs).
    ``optimizer``: a ``mi.ad.Adam`` to fill with the field's parameters and saved moments.
    """
    return from_arrays(*read(path), path, kind, optimizer)


def from_arrays(meta: dict, arrays: dict, path, kind: str | None = None, optimizer=None):
    """``load`` of a checkpoint already ``read`` (``path`` names it in errors)."""
    if kind is not None and meta["kind"] != kind:
        raise InputError(f"checkpoint {path} holds a {meta['kind']!r} field, not {kind!r}")
    try:
        # (options added since a checkpoint was written take the value it was trained with)
        field = make_field(meta["kind"], **{**LEGACY_OPTIONS.get(meta["kind"], {}), **meta["config"]})
    except (TypeError, ValueError) as e:
        raise InputError(f"checkpoint {path} has an invalid field configuration: {e}") from None
    missing = [n for n in field.params if f"param/{n}" not in arrays]
    if missing:
        raise InputError(f"checkpoint {path} lacks parameters {', '.join(missing)}")
    try:
        field.set_params({n: mi.TensorXf(arrays[f"param/{n}"].astype(np.float32)) for n in field.params})
    except ValueError as e:
        raise InputError(f"checkpoint {path}: {e}") from None
    if optimizer is not None:
        attach(optimizer, field, arrays)
    grid = None
    if meta.get("occupancy"):
        try:
            grid = OccupancyGrid.from_arrays(meta["occupancy"], {k[len("occupancy/"):]: v for k, v in arrays.items()
                                                                 if k.startswith("occupancy/")})
        except (KeyError, TypeError, ValueError) as e:
            raise InputError(f"checkpoint {path} has an invalid occupancy grid: {e}") from None
    return field, meta, grid


def attach(optimizer, field, arrays: dict | None = None) -> None:
    """Register the field's parameters (and the checkpoint's extra ones) with an Adam
    optimiser, restoring saved moments."""
    extra = {k[len("extra/"):]: mi.TensorXf(v.astype(np.float32)) for k, v in (arrays or {}).items()
             if k.startswith("extra/")}
    for name, value in {**field.params, **extra}.items():
        optimizer[name] = value
        if arrays and f"adam/{name}/m" in arrays:
            set_adam_moments(optimizer, name, int(arrays[f"adam/{name}/t"]),
                             arrays[f"adam/{name}/m"].astype(np.float32).reshape(-1),
                             arrays[f"adam/{name}/v"].astype(np.float32).reshape(-1))


# Dr.Jit's optimisers have no public accessor for their moments: ``Optimizer.state`` (a
# declared attribute) maps a parameter to (value, promoted, learning rate, extra), and Adam's
# extra is (step count t, first moment m, second moment v, v_max). These two functions are the
# only places that read that layout (drjit 1.5's ``drjit/opt.py``, ``Adam._reset``).
def adam_moments(optimizer, name: str) -> tuple:
    """(t ``mi.UInt32``, m ``mi.Float``, v ``mi.Float``) of parameter ``name``."""
    t, m, v, _ = optimizer.state[name][3]
    return t, m, v


def set_adam_moments(optimizer, name: str, t: int, m, v) -> None:
    """Set parameter ``name``'s step count ``t`` and moments ``m``, ``v`` (flat float32)."""
    value, promoted, lr, (_, _, _, v_max) = optimizer.state[name]
    optimizer.state[name] = value, promoted, lr, (dr.opaque(mi.UInt32, t), mi.Float(m), mi.Float(v), v_max)


def save_materials(path, material, info: dict | None = None) -> None:
    """Add a ``fields.material.MaterialField`` (and ``info``: how it was fitted) to the
    checkpoint ``path``, replacing any it held; atomic."""
    meta, arrays = read(path)
    arrays = {k: v for k, v in arrays.items() if not k.startswith("material/")}
    meta["materials"] = {"config": material.config(), "info": info or {}}
    arrays["meta"] = np.array(json.dumps(meta))
    for name, value in material.params.items():
        arrays[f"material/{name}"] = value.numpy()
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def load_materials(path):
    """The checkpoint's ``MaterialField``, or None where it has none (a field trained
    without --materials)."""
    return materials_of(*read(path), path)


def materials_of(meta: dict, arrays: dict, path):
    """``load_materials`` of a checkpoint already ``read`` (``path`` names it in errors)."""
    if not meta.get("materials"):
        return None
    try:
        material = MaterialField(**meta["materials"]["config"])
        material.set_params({n: mi.TensorXf(arrays[f"material/{n}"].astype(np.float32)) for n in material.params})
    except (KeyError, TypeError, ValueError, InputError) as e:
        raise InputError(f"checkpoint {path} has invalid materials: {e}") from None
    return material


def frame_of(meta: dict, path) -> Frame:
    """The ``Frame`` a checkpoint's field was trained in (the identity for older ones)."""
    return Frame.from_json(meta.get("frame"), f"checkpoint {path}")
