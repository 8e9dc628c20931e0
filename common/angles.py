"""The one angle wrap of cloudwing (heading measurement and the Cloud's heading estimate)."""

from __future__ import annotations

import math


def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi].  Python's float ``%`` (fmod, then moved into [0, 2 pi)) rather
    than ``math.fmod``, which numba cannot compile: the Cloud's compiled tick compiles
    this source (:mod:`cloud_node.tick_kernel`), and both give the same bits for every
    finite angle (an infinite one gives NaN, where ``math.fmod`` raised)."""
    w = (a + math.pi) % (2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi
