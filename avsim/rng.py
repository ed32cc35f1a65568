"""Seeds: one root seed → per session → per subsystem ``numpy.random.Generator``.

Each stream is keyed by (root seed, scope, index, subsystem name), so adding a draw in one subsystem
never shifts another, and a session's streams do not depend on which worker runs it.
"""

from __future__ import annotations

import zlib

import numpy as np

MAX_SEED = 2**63 - 1


def _key(name: str) -> int:
    return zlib.crc32(name.encode())


def stream(seed: int, scope: str, index: int, subsystem: str) -> np.random.Generator:
    """A Generator for ``subsystem`` of item ``index`` in ``scope`` ("session", "person", …)."""
    ss = np.random.SeedSequence(entropy=seed, spawn_key=(_key(scope), index, _key(subsystem)))
    return np.random.Generator(np.random.PCG64(ss))


def substream(seed: int, *keys: int) -> np.random.Generator:
    """A Generator keyed by a seed drawn from a :func:`stream` and integer ``keys`` (a frame, a scan, a
    fixed tag): draws that must not depend on which other items were drawn (e.g. one scan's noise
    whatever scans are cast)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), *(int(k) for k in keys)])))


def fixed(purpose: str) -> np.random.Generator:
    """A Generator for a draw that no run varies, named by its ``purpose``: a fixed scene's validation draw,
    the fit's reading of its base preset (a fixed scene draws nothing from it but its occluders)."""
    return stream(0, "fixed", 0, purpose)


def draw_root_seed() -> int:
    """A fresh root seed from the OS, for runs that give none (it is recorded in the output)."""
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0] & MAX_SEED)
