"""Plant emulator: SEA physics (locked output and weighted link), encoders and human disturbances."""

__version__ = "0.1.0"
