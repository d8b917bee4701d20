"""Image files: PNG (8-bit sRGB, through imageio) and EXR (linear float, through OpenEXR).

All arrays are float32 (H, W, C) with C = 3 (RGB) or 4 (RGBA); PNG values are sRGB-encoded
in [0, 1], EXR values linear. Writers are atomic: they write a temporary file beside the
target and rename it, so an interrupted write never leaves a half-written file behind.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import OpenEXR

from ..errors import InputError, MissingFileError


@contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path beside ``path``; on success rename it to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files; give ordinary permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def save_figure(fig, path, dpi: int = 110) -> None:
    """Save and close a matplotlib figure, atomically."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi)
    plt.close(fig)


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, None)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def unpremultiply(values: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """Values premultiplied by ``alpha`` (broadcastable) divided by it again: straight values,
    0 where alpha is (nearly) 0."""
    return np.where(alpha > 1e-6, values / np.maximum(alpha, 1e-6), 0.0)


def write_png(path, image: np.ndarray) -> None:
    """Write an sRGB-encoded float image in [0, 1] (values are clipped) as 8-bit PNG."""
    data = np.round(np.clip(np.asarray(image, np.float32), 0.0, 1.0) * 255.0).astype(np.uint8)
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, data, extension=".png")


def write_exr(path, image: np.ndarray) -> None:
    """Write a linear float image as a ZIP-compressed EXR (channels RGB or RGBA)."""
    data = np.ascontiguousarray(image, dtype=np.float32)
    name = {3: "RGB", 4: "RGBA"}[data.shape[-1]]
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp, OpenEXR.File(header, {name: data}) as f:
        f.write(str(tmp))


def read_image(path) -> np.ndarray:
    """Read a PNG/JPEG (-> sRGB values in [0, 1]) or EXR (-> linear values) as float32.

    Grey images become RGB; the result has 3 or 4 channels. Raises ``ValueError``
    naming the file when it cannot be read.
    """
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"image {path} does not exist")
    if path.suffix.lower() == ".exr":
        try:
            with OpenEXR.File(str(path)) as f:
                channels = f.channels()
                if "RGBA" in channels:
                    data = channels["RGBA"].pixels
                elif "RGB" in channels:
                    data = channels["RGB"].pixels
                else:
                    data = np.stack([channels[c].pixels for c in "RGBA" if c in channels], -1)
        except Exception as e:
            raise InputError(f"cannot read EXR image {path}: {e}") from None
        data = np.asarray(data, np.float32)
    else:
        try:
            raw = iio.imread(path, plugin="pillow")
        except Exception as e:
            raise InputError(f"cannot read image {path}: {e}") from None
        scale = 65535.0 if raw.dtype == np.uint16 else 255.0
        data = raw.astype(np.float32) / scale
    if data.ndim == 2:
        data = data[..., None]
    if data.shape[-1] in (1, 2):  # grey or grey+alpha
        data = np.concatenate([np.repeat(data[..., :1], 3, -1), data[..., 1:]], -1)
    if data.ndim != 3 or data.shape[-1] not in (3, 4):
        raise InputError(f"image {path} has shape {data.shape}; expected (H, W, 3 or 4)")
    return data
