"""Reads conegrid's MCAP recording back with the `mcap` package (Foxglove's reader) and
its protobuf and ROS 2 decoders, and checks the last map against the offline `.npy`.

    python3 check_mcap.py RECORDING.mcap EXPECTED.npy [TOPIC,TOPIC,...] [COSTMAP.npy]

The last /map/grid message (foxglove.Grid) must equal the .npy bit for bit; the last /map
(nav_msgs/msg/OccupancyGrid, CDR) must have its size and origin, -1 exactly where the map
is unknown and 0..100 elsewhere. Exits 1 with the reason otherwise. Run by
tests/it/foxglove.rs. The third argument lists the channels that must have messages
(default: those of `conegrid map` on scans). With a
fourth argument, the last /costmap (foxglove.Grid of uint8 costs) must equal that
`PREFIX.costmap.npy` bit for bit; with `live` instead (the live node's costmap follows
its own publication period, so no file equals it), the last /costmap must cover the
map's corner cell size, hold lethal (254) cells and only nav2's costs.
"""

import sys

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders

UNKNOWN = np.iinfo(np.int32).min
EXPECTED_TOPICS = {"/map/grid", "/map", "/pose", "/trajectory", "/scan", "/progress"}


def main(path, npy_path, topics_wanted=None, costmap_npy=None):
    wanted = set(topics_wanted.split(",")) if topics_wanted else EXPECTED_TOPICS
    expected = np.load(npy_path)
    last = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoders(), Ros2Decoders()])
        topics = {c.topic for c in reader.get_summary().channels.values()}
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(
                topics=["/map/grid", "/map", "/costmap"]):
            last[channel.topic] = decoded
    missing = wanted - topics
    if missing:
        sys.exit(f"{path}: channels missing: {sorted(missing)} (has {sorted(topics)})")
    grid = last.get("/map/grid")
    if grid is None:
        sys.exit(f"{path}: no /map/grid message")
    height, width = expected.shape
    if (grid.column_count, grid.cell_stride, grid.row_stride) != (width, 8, 8 * width):
        sys.exit(f"{path}: grid is {grid.column_count} columns, strides "
                 f"{grid.cell_stride}/{grid.row_stride}; expected {width} columns")
    cells = np.frombuffer(grid.data, dtype=np.dtype([("log_odds", "<i4"), ("p", "<f4")]))
    log_odds = cells["log_odds"].reshape(-1, width)[::-1]  # the grid's row 0 is the lowest y
    if log_odds.shape != expected.shape or not np.array_equal(log_odds, expected):
        sys.exit(f"{path}: the last grid differs from {npy_path} "
                 f"({log_odds.shape} against {expected.shape})")
    ros = last.get("/map")
    if ros is None:
        sys.exit(f"{path}: no /map message")
    occupancy = np.asarray(ros.data, dtype=np.int8).reshape(ros.info.height, ros.info.width)[::-1]
    if occupancy.shape != expected.shape:
        sys.exit(f"{path}: /map is {occupancy.shape}, expected {expected.shape}")
    corner = (grid.pose.position.x, grid.pose.position.y)
    if (ros.info.origin.position.x, ros.info.origin.position.y) != corner:
        sys.exit(f"{path}: /map's origin differs from /map/grid's {corner}")
    unknown = expected == UNKNOWN
    if not ((occupancy == -1) == unknown).all() or not (
            (occupancy[~unknown] >= 0) & (occupancy[~unknown] <= 100)).all():
        sys.exit(f"{path}: /map's unknown cells are not the map's")
    if costmap_npy == "live":
        shown = last.get("/costmap")
        if shown is None:
            sys.exit(f"{path}: no /costmap message")
        got = np.frombuffer(shown.data, dtype=np.uint8)
        if shown.cell_stride != 1 or got.size != shown.column_count * (got.size // max(shown.column_count, 1)):
            sys.exit(f"{path}: /costmap is not a grid of one uint8 per cell")
        if shown.cell_size.x != grid.cell_size.x or not (got == 254).any():
            sys.exit(f"{path}: /costmap has another cell size or no lethal cell")
    elif costmap_npy:
        costs = np.load(costmap_npy)
        shown = last.get("/costmap")
        if shown is None:
            sys.exit(f"{path}: no /costmap message")
        rows, cols = costs.shape
        if (shown.column_count, shown.cell_stride, shown.row_stride) != (cols, 1, cols):
            sys.exit(f"{path}: /costmap is {shown.column_count} columns, expected {cols}")
        got = np.frombuffer(shown.data, dtype=np.uint8).reshape(-1, cols)[::-1]
        if got.shape != costs.shape or not np.array_equal(got, costs):
            sys.exit(f"{path}: the last /costmap differs from {costmap_npy}")
        corner = (shown.pose.position.x, shown.pose.position.y)
        if corner != (grid.pose.position.x, grid.pose.position.y):
            sys.exit(f"{path}: /costmap's origin {corner} is not the map's")
    print(f"{path}: {width} x {height} cells equal {npy_path}; channels {sorted(topics)}")


if __name__ == "__main__":
    main(*sys.argv[1:5])
