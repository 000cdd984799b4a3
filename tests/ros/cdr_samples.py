"""Prints one JSON object: for each message type conegrid publishes or subscribes to, the
hex of a fixed sample serialized by Cyclone DDS (XCDR1, little-endian, with the 4-byte
encapsulation header). tests/ros.rs builds the same samples with conegrid's structs and
compares the bytes both ways."""

import json
import struct

import ros_idl as r

ident = r.Quaternion(0.0, 0.0, 0.0, 1.0)
header = r.Header(r.Time(1663967375, 548411329), "base_scan")
samples = {
    "LaserScan": r.LaserScan(
        header, -3.125, 3.125, 0.0175, 0.0001, 0.2, 0.12, 12.0, [1.5, float("inf"), 0.25], [7.0]
    ),
    "Range": r.Range(r.Header(r.Time(7, 9), "sonar_0"), 1, 0.5, 0.02, 4.0, 1.25),
    "TFMessage": r.TFMessage(
        [
            r.TransformStamped(
                r.Header(r.Time(5, 6), "odom"),
                "base_footprint",
                r.Transform(r.Vector3(1.0, 2.0, 0.0), r.Quaternion(0.0, 0.0, 0.3826834, 0.9238795)),
            ),
            r.TransformStamped(
                r.Header(r.Time(5, 7), "base_link"),
                "laser",
                r.Transform(r.Vector3(-0.1, 0.0, 0.2), ident),
            ),
        ]
    ),
    "Odometry": r.Odometry(
        r.Header(r.Time(3, 4), "odom"),
        "base_link",
        r.PoseWithCovariance(
            r.Pose(r.Point(1.25, -2.5, 0.0), ident), [i * 0.5 for i in range(36)]
        ),
        r.TwistWithCovariance(
            r.Twist(r.Vector3(0.3, 0.0, 0.0), r.Vector3(0.0, 0.0, 0.1)), [-0.25 * i for i in range(36)]
        ),
    ),
    "MapMetaData": r.MapMetaData(
        r.Time(11, 12), 0.05, 3, 2, r.Pose(r.Point(-1.5, 2.25, 0.0), ident)
    ),
    "OccupancyGrid": r.OccupancyGrid(
        r.Header(r.Time(11, 12), "map"),
        r.MapMetaData(r.Time(11, 12), 0.05, 3, 2, r.Pose(r.Point(-1.5, 2.25, 0.0), ident)),
        [-1, 0, 100, 50, -1, 7],
    ),
    "OccupancyGridUpdate": r.OccupancyGridUpdate(
        r.Header(r.Time(11, 13), "map"), 64, 128, 2, 1, [100, -1]
    ),
    # Two points of x, y, z (FLOAT32 = 7) and a UINT16 (4) ring, 16 bytes each; a field
    # name of odd length before the offsets.
    "PointCloud2": r.PointCloud2(
        r.Header(r.Time(21, 22), "os_lidar"),
        1,
        2,
        [r.PointField("x", 0, 7, 1), r.PointField("y", 4, 7, 1), r.PointField("z", 8, 7, 1),
         r.PointField("ring", 12, 4, 1)],
        False,
        16,
        32,
        list(struct.pack("<3fHxx3fHxx", 1.5, -2.25, 0.5, 3, 4.0, 0.125, -1.0, 7)),
        True,
    ),
}
print(json.dumps({name: msg.serialize().hex() for name, msg in samples.items()}))
