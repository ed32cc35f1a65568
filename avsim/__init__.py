"""avsim: a simulator and synthetic-data generator for audio-visual pedestrian awareness.

``import avsim`` needs only numpy; each sensor's heavy dependency is imported by its adapter.
"""

__version__ = "0.1.0"
