"""avsim: a simulator and synthetic-data generator for audio-visual pedestrian awareness.

``import avsim`` needs only numpy; each sensor's heavy dependency is imported by its adapter.
"""

__version__ = "0.1.0"


def open(path):  # noqa: A001  (avsim.open, like io.open)
    """Open a dataset folder: ``avsim.open(DIR).sessions[0].samples``. See :mod:`avsim.dataset`."""
    from .dataset import open as _open  # noqa: PLC0415

    return _open(path)
