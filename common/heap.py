"""The garbage collector kept off the control path (issue #12).

A full collection walks every container object the process holds.  A fleet Cloud holds
its designs, models, scenarios and Zenoh objects, and one full collection there took
56 ms a few ticks into a real-time flight: three ticks in which no UAV of the process got
its control packet in time.  Once a node has built everything it flies with,
:func:`settle_heap` collects once and freezes what is left (``gc.freeze``): later collections
walk only what the flight itself allocated since.
"""

from __future__ import annotations

import gc


def settle_heap() -> None:
    """Collect, then exempt every surviving object from later collections."""
    gc.collect()
    gc.freeze()
