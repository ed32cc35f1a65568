"""avsim's pytest plugin (entry point ``pytest11``; active wherever avsim is installed).

Fixtures, each parametrisable indirectly with a dict of its function's arguments::

    @pytest.mark.parametrize("avsim_clip", [{"snr_db": 30}, {"snr_db": 10, "rt60_s": 0.8}], indirect=True)
    def test_my_tdoa(avsim_clip):
        assert_tdoa_close(my_tdoa(avsim_clip.signals, avsim_clip.fs_hz), avsim_clip, tol_samples=1)

* ``avsim_clip`` — :func:`avsim.testing.footstep_clip` (default: the lab, 5 s, seed 1);
* ``avsim_source_clip`` — :func:`avsim.testing.source_clip` (default: an impulse at (1.2, 0.7, 0.4) m,
  anechoic, no noise).

Clips are deterministic and read-only, so each distinct parameter set is rendered once per test run.
"""

from __future__ import annotations

import json
from functools import lru_cache

import pytest

DEFAULT_SOURCE = {"position": (1.2, 0.7, 0.4)}


def _key(params: dict) -> str:
    return json.dumps(params, sort_keys=True, default=lambda v: v.tolist() if hasattr(v, "tolist") else repr(v))


@lru_cache(maxsize=16)
def _footstep(key: str):
    from avsim.testing import footstep_clip

    return footstep_clip(**json.loads(key))


@lru_cache(maxsize=16)
def _source(key: str):
    from avsim.testing import source_clip

    return source_clip(**json.loads(key))


def _params(request, default: dict) -> dict:
    params = getattr(request, "param", None) or {}
    if not isinstance(params, dict):
        raise TypeError(f"{request.fixturename}: parametrise it with a dict of arguments, got {params!r}")
    return {**default, **params}


@pytest.fixture
def avsim_clip(request):
    """An :class:`avsim.testing.Clip` of people walking (``footstep_clip(**param)``)."""
    return _footstep(_key(_params(request, {})))


@pytest.fixture
def avsim_source_clip(request):
    """An :class:`avsim.testing.Clip` of a controlled source (``source_clip(**param)``)."""
    return _source(_key(_params(request, DEFAULT_SOURCE)))
