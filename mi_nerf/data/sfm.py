"""Structure from motion in-process: COLMAP's own pipeline through ``pycolmap``, from a folder of
images to a reconstruction (cameras, poses, points) that ``colmap`` reads as a capture.

The stages, each COLMAP's with its defaults unless named here:

1. features: SIFT on every image, resized to at most ``max_size`` pixels on its longer side (the
   default 1 000 keeps a phone's photos to a few seconds each on 2 cores); one camera shared by
   all images (``CameraMode.SINGLE``, as a phone capture or a video is), of ``camera_model``
   (default ``OPENCV``: focal lengths, principal point and four distortion coefficients, as
   nerfstudio's ``ns-process-data`` asks for);
2. matching: ``exhaustive`` (every pair: robust for up to a few hundred photos in any order) or
   ``sequential`` (each image against its next ``SEQUENTIAL_OVERLAP``: frames of a video, in
   order); ``auto`` takes sequential for ordered frames (a video's) or more than
   ``EXHAUSTIVE_MAX`` images, exhaustive otherwise;
3. mapping: incremental mapping; of the reconstructions it makes, the one that registers the
   most images is kept.

The pipeline runs on the CPU (``Device.cpu``) with a fixed seed, so that one machine gives one
answer. COLMAP's log goes to its own files (``pycolmap.logging``), not the terminal.
"""
from __future__ import annotations

from pathlib import Path

from ..errors import InputError

MATCHERS = ("auto", "exhaustive", "sequential")
EXHAUSTIVE_MAX = 200
SEQUENTIAL_OVERLAP = 10
MIN_REGISTERED = 3


def features(database: Path, images: Path, names: list, camera_model: str = "OPENCV", max_size: int = 1000) -> None:
    """Stage 1: SIFT features of ``names`` (files in ``images``) into the ``database``."""
    import pycolmap
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera_model
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = int(max_size)
    pycolmap.extract_features(str(database), str(images), image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)


def match(database: Path, matcher: str, count: int, ordered: bool = False) -> str:
    """Stage 2: the image pairs of ``matcher`` (``MATCHERS``; ``auto`` by the ``count`` of
    images and whether they are ``ordered`` frames) matched and verified into the
    ``database``; returns the matcher used."""
    import pycolmap
    if matcher not in MATCHERS:
        raise InputError(f"poses: matcher must be one of {', '.join(MATCHERS)}, not {matcher!r}")
    if matcher == "auto":
        matcher = "sequential" if ordered or count > EXHAUSTIVE_MAX else "exhaustive"
    if matcher == "exhaustive":
        pycolmap.match_exhaustive(str(database), device=pycolmap.Device.cpu)
    else:
        pairing = pycolmap.SequentialPairingOptions()
        pairing.overlap = SEQUENTIAL_OVERLAP
        pycolmap.match_sequential(str(database), pairing_options=pairing, device=pycolmap.Device.cpu)
    return matcher


def mapping(database: Path, images: Path, work: Path, on_image=None):
    """Stage 3: incremental mapping; the reconstruction that registers the most images, or None
    where none was made. ``on_image``: called after each image is registered."""
    import pycolmap
    options = pycolmap.IncrementalPipelineOptions()
    options.random_seed = 0
    work.mkdir(parents=True, exist_ok=True)
    found = pycolmap.incremental_mapping(str(database), str(images), str(work), options,
                                         next_image_callback=on_image)
    if not found:
        return None
    return max(found.values(), key=lambda r: r.num_reg_images())


def quiet() -> None:
    """COLMAP's log to its log files only (warnings and errors still reach the terminal)."""
    import pycolmap
    pycolmap.logging.minloglevel = 1
    pycolmap.logging.logtostderr = False
    pycolmap.logging.alsologtostderr = False
