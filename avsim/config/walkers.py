"""Walkers: the population the individuals are drawn from, and how they move."""

from __future__ import annotations

from dataclasses import dataclass

from .core import param

FOOTWEAR = ("hard", "sneaker", "soft")


@dataclass(frozen=True)
class WalkerConfig:
    # The population (each individual draws uniformly from these [low, high] ranges).
    height_range_m: tuple = param((1.5, 1.95), 1.2, 2.2, pair=True)
    girth_range: tuple = param((0.9, 1.15), 0.7, 1.4, pair=True,
                               doc="body width factor relative to a height-proportional build")
    speed_range_mps: tuple = param((1.0, 1.35), 0.4, 1.9, pair=True, doc="preferred walking speed")
    step_length_factor_range: tuple = param((0.37, 0.45), 0.25, 0.6, pair=True,
                                            doc="preferred step length / body height")
    stride_cv_range: tuple = param((0.01, 0.03), 0.0, 0.1, pair=True,
                                   doc="coefficient of variation of step time")
    asymmetry_range: tuple = param((0.0, 0.03), 0.0, 0.15, pair=True,
                                   doc="left/right step-time asymmetry (fraction)")
    heel_to_toe_range_s: tuple = param((0.12, 0.17), 0.05, 0.3, pair=True,
                                       doc="heel strike to toe (forefoot) contact")
    level_range_db: tuple = param((45.0, 75.0), 20.0, 100.0, pair=True,
                                  doc="heel-strike level, dB SPL at 1 m")
    step_level_jitter_db: float = param(2.0, 0.0, 10.0, doc="per-step level std. dev.")
    toe_level_offset_db: float = param(-8.0, -40.0, 0.0, doc="toe contact relative to heel")
    footwear: tuple = param(FOOTWEAR, choices=FOOTWEAR, doc="footwear an individual draws from")
    # Motion.
    wall_margin_m: float = param(0.55, 0.2, 3.0, doc="closest approach of a walker's centre to a wall")
    rig_keepout_radius_m: float = param(0.9, 0.3, 5.0,
                                        doc="closest approach of a walker's centre to the rig axis")
    max_accel_mps2: float = param(1.5, 0.3, 5.0)
    pause_probability: float = param(0.3, 0.0, 1.0, doc="chance to pause at a reached goal")
    pause_range_s: tuple = param((1.5, 5.0), 1.5, 60.0, pair=True,
                                 doc="pause length (>= 1.5 s leaves time for the closing steps)")
    view_goal_fraction: float = param(0.45, 0.0, 1.0,
                                      doc="share of goals drawn inside the camera's view wedge")
    personal_space_m: float = param(0.7, 0.3, 2.0, doc="social-force range between walkers")
    trajectory_rate_hz: float = param(100.0, 50.0, 1000.0, doc="rate of trajectory.csv rows")
