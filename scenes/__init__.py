"""Scene presets (TOML), packaged as avsim.scenes."""
