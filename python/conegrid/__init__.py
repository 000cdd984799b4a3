"""conegrid: exact integer occupancy-grid mapping of range-sensor streams, with numpy.

The extension module (the Rust crate in python/) does the work; this package re-exports
it, so that the type stubs (__init__.pyi, py.typed) sit beside it. See docs/python.md.
"""

from .conegrid import *  # noqa: F401,F403
from .conegrid import __version__  # noqa: F401

__all__ = [
    "Bag",
    "LOGODDS_FRAC_BITS",
    "Mapper",
    "TILE_SIZE",
    "UNKNOWN",
    "read_bag",
    "read_log",
    "time_stream",
]
