"""The audio-visual student (packaged as avsim.train)."""
