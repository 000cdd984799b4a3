"""conegrid: exact integer occupancy-grid mapping of range-sensor streams.

The CPU (rayon) and GPU (wgpu) backends give the same bits. Scans and clouds go in as
numpy arrays, the map comes out as numpy arrays in the layout of ``conegrid map``'s
``PREFIX.npy``. See docs/python.md.
"""

from os import PathLike
from typing import Any, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str
TILE_SIZE: int
"""Cells along a side of one tile (``take_changed_tiles``)."""
UNKNOWN: int
"""The ``log_odds()`` value of a cell never observed."""
LOGODDS_FRAC_BITS: int
"""Fractional bits of the fixed-point log-odds: ``log_odds() / 2**LOGODDS_FRAC_BITS``."""

_Path = Union[str, PathLike[str]]

class ScanArgs(TypedDict):
    """One scan as ``Mapper.insert_scan``'s keyword arguments."""

    ranges: npt.NDArray[np.float32]
    pose: Tuple[float, float, float]
    angle_min: Optional[float]
    angle_increment: Optional[float]
    time: Optional[float]
    sensor: int
    max_range: Optional[float]

class Bag:
    """A ROS 2 bag's robot and its scans placed in the fixed frame (``read_bag``)."""

    @property
    def path(self) -> str: ...
    @property
    def fixed_frame(self) -> str: ...
    @property
    def sensors(self) -> list[str]: ...
    def __len__(self) -> int: ...
    def scans(self) -> list[ScanArgs]:
        """Every scan as a dict of ``insert_scan``'s keyword arguments."""

def read_bag(path: _Path) -> Bag:
    """Reads a ROS 2 bag (directory, .db3 or .mcap) as ``conegrid map BAG`` does."""

def read_log(path: _Path, sensor: str = "lidar", skip_bad_lines: bool = False) -> list[ScanArgs]:
    """Reads a text log for the robot ``sensor`` names; each scan as keyword arguments."""

def time_stream(bag: Bag, repeat: int = 5, **options: Any) -> dict[str, Any]:
    """The Rust streaming latency of ``bag``'s scans (``conegrid bench --stream``)."""

class Mapper:
    """An occupancy-grid mapper: scans and clouds in, the map out as numpy arrays.

    Raises ``ValueError`` (bad settings), ``OSError`` (files), ``RuntimeError`` (GPU).
    """

    def __init__(
        self,
        *,
        sensor: Union[str, _Path, Bag] = "lidar",
        resolution: float = 0.05,
        backend: str = "auto",
        fusion: Optional[str] = None,
        filter: Optional[str] = None,
        p_hit: Optional[float] = None,
        p_miss: Optional[float] = None,
        clamp_min: Optional[float] = None,
        clamp_max: Optional[float] = None,
        prior: Optional[float] = None,
        max_range: Optional[float] = None,
        window: Optional[Tuple[float, float]] = None,
        decay: Optional[float] = None,
        occupied_threshold: Optional[float] = None,
        batch: int = 1024,
        matching: bool = False,
    ) -> None: ...
    def insert_scan(
        self,
        ranges: npt.NDArray[np.float32],
        pose: Sequence[float],
        angle_min: Optional[float] = None,
        angle_increment: Optional[float] = None,
        time: Optional[float] = None,
        sensor: int = 0,
        max_range: Optional[float] = None,
    ) -> None:
        """Inserts one scan: float32 ranges (m; NaN left out, inf a no-return) from pose (x, y, theta) of the base."""
    def insert_cloud(
        self,
        points: npt.NDArray[np.float32],
        pose: npt.NDArray[np.float64],
        time: Optional[float] = None,
    ) -> None:
        """Inserts an N×3 float32 cloud (sensor frame) at a 4×4 map ← sensor pose."""
    def insert_log(self, log: Union[_Path, Bag], skip_bad_lines: bool = False) -> None:
        """Inserts every scan of a text log, a bag path, or a ``Bag``."""
    def log_odds(self) -> npt.NDArray[np.int32]:
        """Fixed-point log-odds, (height, width), row 0 at the largest y; = PREFIX.npy."""
    def probability(self) -> npt.NDArray[np.float32]:
        """p(occupied) per cell, NaN where unobserved; ``log_odds()``'s layout."""
    def occupancy(self) -> npt.NDArray[np.int8]:
        """ROS OccupancyGrid values (-1, 0..100); ``log_odds()``'s layout."""
    @property
    def resolution(self) -> float: ...
    @property
    def origin(self) -> Tuple[float, float]:
        """Metres of the lower-left corner of the arrays' lower-left cell."""
    @property
    def origin_cell(self) -> Tuple[int, int]: ...
    @property
    def backend(self) -> str: ...
    def cell_at(self, x: float, y: float) -> Optional[int]:
        """The fixed-point log-odds at (x, y) metres, None where unobserved."""
    def read_region(self, x: int, y: int, width: int, height: int) -> npt.NDArray[np.int32]:
        """Log-odds of a rectangle of cells (lower-left cell x, y)."""
    def take_changed_tiles(self) -> list[Tuple[int, int]]:
        """Tiles changed since the last call."""
    def poses(self) -> npt.NDArray[np.float64]:
        """N×3 (x, y, theta) each scan went in at (matched with ``matching=True``)."""
    def save(self, prefix: _Path) -> dict[str, str]:
        """Writes PREFIX.pgm/.yaml/.png/.npy/.state.json as ``conegrid map`` does."""
    def stats(self) -> dict[str, int]: ...
    def take_notes(self) -> list[str]: ...
