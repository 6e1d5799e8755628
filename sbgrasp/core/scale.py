"""The object scale classes: graspable small (GSS), graspable difficult-size (GDS), large."""

from __future__ import annotations

SCALE_CLASSES: tuple[str, ...] = ("GSS", "GDS", "large")
