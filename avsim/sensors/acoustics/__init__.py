"""Acoustics: footstep sounds, the fast room engine, ambient noise and the microphone model.

Public entry points (heavy dependencies — pyroomacoustics, scipy, soundfile — load on first use):

* :func:`write_audio` — one session's ``audio.wav`` and its meta dict,
* :func:`write_rir` — the engine's 4-channel RIR at a point (``avsim rir``),
* :func:`engine_for` / :func:`room_spec` — the room engine itself.
"""

from .engine import RoomEngine, engine_for
from .render import render_session, write_audio, write_rir
from .room import RoomSpec, room_spec

__all__ = ["RoomEngine", "RoomSpec", "engine_for", "render_session", "room_spec", "write_audio", "write_rir"]
