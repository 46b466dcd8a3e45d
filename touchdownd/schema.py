"""Field helpers of the configuration schema: bounds kept in dataclass field metadata.

The schema is a set of frozen dataclasses; a numeric field states its bounds
with ``num`` (a number) or ``span`` (a tuple of numbers, each element
bounded), and ``touchdownd.config`` checks them when it loads YAML.

This module sits below ``touchdownd.config`` and ``touchdownd.camera_model``
and imports nothing from touchdownd, so a schema dataclass that the pure core
needs (``CameraModel``, used by ``touchdownd.geometry``) can live outside the
loader: importing the geometry then no longer imports the loader, which
imports the perception and (formerly) the vehicle side.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any


def bounds(lo: float | None = None, hi: float | None = None, doc: str = "") -> dict[str, Any]:
    """Field metadata: the closed range [lo, hi] (None: unbounded) and what the field means."""
    return {"lo": lo, "hi": hi, "doc": doc}


def num(default: float | None, lo: float | None = None, hi: float | None = None, doc: str = "") -> Any:
    """A bounded number field (units as the field's name says); a ``float | None`` field may default to None."""
    return field(default=default, metadata=bounds(lo, hi, doc))


def span(
    default: tuple[float, ...], lo: float | None = None, hi: float | None = None, doc: str = "", ordered: bool = True
) -> Any:
    """A tuple field of numbers, each element in [lo, hi] (units as the field's name says). A pair
    is a [low, high] range unless ``ordered`` is False (a vector, e.g. an offset)."""
    return field(default=default, metadata={**bounds(lo, hi, doc), "ordered": ordered})
