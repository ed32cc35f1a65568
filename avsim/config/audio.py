"""The microphone array, footstep sound, room acoustics engine and ambient noise."""

from __future__ import annotations

from dataclasses import dataclass

from .core import param


@dataclass(frozen=True)
class MicArrayConfig:
    radius_m: float = param(0.5, 0.02, 2.0, doc="each mic's distance from the rig axis")
    height_m: float = param(1.0, 0.05, 5.0, doc="mic plane above the floor")
    yaw_deg: float = param(0.0, -180.0, 180.0, doc="azimuth of mic 0 (0 = +x); mics follow at +90°")
    fs_hz: int = param(48000, choices=(8000, 16000, 22050, 24000, 32000, 44100, 48000, 96000))


@dataclass(frozen=True)
class AudioConfig:
    enabled: bool = param(True, doc="render audio.wav")
    speed_of_sound_mps: float = param(343.0, 300.0, 370.0)
    footstep_source_height_m: float = param(0.03, 0.005, 0.2,
                                            doc="acoustic source height of a foot contact")
