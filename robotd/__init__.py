"""robotd: the daemon that localises a differential-drive robot in a corridor.

The package version below is the software version written into every log header.
"""

__version__ = "0.1.0"
