"""The one angle wrap of cloudwing (heading measurement and the Cloud's heading estimate)."""

from __future__ import annotations

import math


def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi
