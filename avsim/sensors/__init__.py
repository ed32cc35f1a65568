"""The rig's sensors, each written for one session by a writer of the same shape::

    write_audio(world, session_dir, rng_for, *, progress=None) -> SensorOutput
    write_camera(world, session_dir, rng_for, *, select=None, progress=None, pose=None) -> SensorOutput
    write_lidar(world, session_dir, rng_for, *, select=None, progress=None, pose=None) -> SensorOutput

``world`` — the session's :class:`avsim.world.World` (or a stand-in with what the sensor reads);
``rng_for(name)`` — the session's named Generators (each sensor draws from its own names only);
``select`` — the frame or scan indices to write (None: all; the generator passes the samples' ones in
``samples.sensors = "samples"``; audio is one continuous stream and takes none); ``progress(done, total)``;
``pose(walker, t)`` — the posed bodies, in place of :func:`avsim.world.bodies.pose_bodies` (tests).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class SensorOutput:
    """What a sensor's writer hands back to the session besides its files.

    ``meta`` — its section of meta.json, laid over the calibration :func:`avsim.generate.session_meta`
    takes from the config; ``footstep_columns`` — per-contact columns for footsteps.csv, in
    ``world.footsteps()`` order (audio: each event's SNR per mic and per octave band); ``room`` — values it
    measured of the room, for meta.json's ``room`` (audio: the broadband T30, ``rt60_s``)."""

    meta: dict
    footstep_columns: dict[str, np.ndarray] = field(default_factory=dict)
    room: dict = field(default_factory=dict)


__all__ = ["SensorOutput"]
