"""Footstep sound presets and banks, packaged as avsim.footsteps."""
