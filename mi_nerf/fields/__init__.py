"""Radiance fields, (x, d) -> (sigma, rgb): the base class (``base``), the report's network
(``classic``), the Instant-NGP-style hash-grid field (``hashgrid``), and what they are built
of (``encoding``, ``mlp``; ``frozen`` replays recorded kernels).

``make_field(kind, **config)`` builds the field named ``kind`` (a key of ``FIELDS``: the name
used in XML, on the command line and in checkpoints).
"""
from __future__ import annotations

from ..errors import InputError
from .base import Field, tracks_gradients
from .classic import ENCODINGS, ClassicField
from .hashgrid import SHADINGS, HashField

__all__ = ["ENCODINGS", "FIELDS", "SHADINGS", "ClassicField", "Field", "HashField", "make_field",
           "tracks_gradients"]

FIELDS = {"classic": ClassicField, "hash": HashField}


def make_field(kind: str, **config) -> Field:
    if kind not in FIELDS:
        raise InputError(f"unknown field {kind!r}; choose one of {', '.join(FIELDS)}")
    return FIELDS[kind](**config)
