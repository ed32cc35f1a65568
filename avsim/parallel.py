"""Calls side by side on the machine's cores."""

from __future__ import annotations

#: Calls run side by side (the machines this runs on have two cores or more).
THREADS = 2


def side_by_side(fn, items) -> list:
    """``[fn(x) for x in items]``, :data:`THREADS` at a time, in the items' order: for calls that spend their
    time in numpy and scipy, which let go of the GIL (the engine's builds, its RIRs, the band filters)."""
    from concurrent.futures import ThreadPoolExecutor

    items = list(items)
    if len(items) < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=min(THREADS, len(items))) as pool:
        return list(pool.map(fn, items))
