"""An independent ROS 2 peer for the point-cloud interoperability test, on Eclipse Cyclone
DDS: a synthetic 3-D lidar as a driver publishes it, and the tf a robot's odometry and
its robot_state_publisher send, then the last nav_msgs/OccupancyGrid received on rt/map.

- rt/points: sensor_msgs/PointCloud2 with the stock sensor-data QoS of a lidar driver
  (best effort, volatile, keep last 5), XCDR1 as rmw_cyclonedds writes it. Each cloud is
  unorganized, x/y/z FLOAT32 and an intensity, 16 bytes a point, in frame `lidar`: a wall
  --wall metres ahead of the lidar, from y = -1 to 1 m, at four heights.
- rt/tf_static: base_link -> lidar, 0.5 m up (tf2's static broadcaster: reliable,
  transient local, keep last 1).
- rt/tf: odom -> base_link, the robot standing at --robot X,Y (reliable, keep last 100),
  one sample before each cloud and one after the last, so every cloud lies between two.

It counts what it sent; the node counts what it received, so the test sees what the
best-effort link dropped. Loopback only (see ros_idl.loopback_config); every wait is
bounded, so it ends by itself.

Usage: cyclone_cloud_peer.py --domain N --out PREFIX [--clouds N] [--wall M]
    [--robot X,Y] [--settle S] [--timeout S]
Writes PREFIX.json (the grid's metadata, the clouds sent and every point in the odom
frame) and PREFIX.bin (its int8 cells); exits 1 when no map came.
"""

import argparse
import json
import struct
import sys
import time

import ros_idl as r

parser = argparse.ArgumentParser()
parser.add_argument("--domain", type=int, required=True)
parser.add_argument("--out", required=True)
parser.add_argument("--clouds", type=int, default=10)
parser.add_argument("--wall", type=float, default=2.0, help="metres from the lidar to the wall")
parser.add_argument("--robot", default="1.02,0.52", help="the robot's x,y in odom")
parser.add_argument("--settle", type=float, default=1.5,
                    help="seconds without a new map after the last cloud before taking the last one")
parser.add_argument("--timeout", type=float, default=60.0)
args = parser.parse_args()
robot_x, robot_y = (float(v) for v in args.robot.split(","))
LIDAR_Z = 0.5

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

started = time.monotonic()
domain = Domain(args.domain, r.loopback_config(args.domain))
participant = DomainParticipant(args.domain)
xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)


def reliable(transient_local, depth):
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        xcdr1,
    )


# rmw_qos_profile_sensor_data, what lidar drivers publish with.
sensor_data = Qos(
    Policy.Reliability.BestEffort,
    Policy.Durability.Volatile,
    Policy.History.KeepLast(5),
    xcdr1,
)
topics = {
    "/tf_static": (r.TFMessage, reliable(True, 1)),
    "/tf": (r.TFMessage, reliable(False, 100)),
    "/points": (r.PointCloud2, sensor_data),
}
writers = {
    name: DataWriter(participant, Topic(participant, "rt" + name, kind, qos=q), qos=q)
    for name, (kind, q) in topics.items()
}
map_qos = reliable(True, 1)
map_reader = DataReader(participant, Topic(participant, "rt/map", r.OccupancyGrid, qos=map_qos), qos=map_qos)

# Wait for conegrid's readers before publishing, so nothing is sent to no one.
while any(not w.get_matched_subscriptions() for w in writers.values()):
    if time.monotonic() - started > args.timeout:
        sys.exit("cyclone_cloud_peer: conegrid's subscriptions never matched")
    time.sleep(0.05)

T0 = 1_700_000_000 * 10**9
PERIOD = 100_000_000  # 10 Hz


def stamp(ns):
    return r.Time(ns // 10**9, ns % 10**9)


def transform(ns, parent, child, x, y, z):
    return r.TransformStamped(
        r.Header(stamp(ns), parent), child,
        r.Transform(r.Vector3(x, y, z), r.Quaternion(0.0, 0.0, 0.0, 1.0)),
    )


# The wall in the lidar's frame: 41 columns 5 cm apart, at 0.3, 0.5, 0.7 and 0.9 m above
# the base (all inside a 0.2..2.0 m band).
points = [(args.wall, -1.0 + 0.05 * i, z - LIDAR_Z) for i in range(41) for z in (0.3, 0.5, 0.7, 0.9)]
data = b"".join(struct.pack("<ffff", x, y, z, 100.0) for x, y, z in points)
fields = [r.PointField(n, o, 7, 1) for n, o in (("x", 0), ("y", 4), ("z", 8), ("intensity", 12))]

writers["/tf_static"].write(r.TFMessage([transform(T0, "base_link", "lidar", 0.0, 0.0, LIDAR_Z)]))
sent = 0
for k in range(args.clouds + 1):
    writers["/tf"].write(r.TFMessage([transform(T0 + k * PERIOD, "odom", "base_link", robot_x, robot_y, 0.0)]))
    if k == args.clouds:
        break
    cloud = r.PointCloud2(
        r.Header(stamp(T0 + k * PERIOD + PERIOD // 2), "lidar"),
        1, len(points), fields, False, 16, 16 * len(points), data, False,
    )
    writers["/points"].write(cloud)
    sent += 1
    time.sleep(0.02)

# The node re-sends its map every publish period; only a new stamp (a new cloud) is news.
last, last_at = None, time.monotonic()
while (last is None or time.monotonic() - last_at < args.settle) and \
        time.monotonic() - started < args.timeout:
    for sample in map_reader.take(N=10):
        if last is None or sample.header.stamp != last.header.stamp:
            last_at = time.monotonic()
        last = sample
    time.sleep(0.02)
if last is None:
    sys.exit(f"cyclone_cloud_peer: sent {sent} clouds, no map received on rt/map")
info = last.info
with open(args.out + ".json", "w") as f:
    json.dump({
        "frame_id": last.header.frame_id,
        "stamp": [last.header.stamp.sec, last.header.stamp.nanosec],
        "resolution": info.resolution,
        "width": info.width,
        "height": info.height,
        "origin": [info.origin.position.x, info.origin.position.y],
        "sent": sent,
        "robot": [robot_x, robot_y],
        "points": [[robot_x + x, robot_y + y, LIDAR_Z + z] for x, y, z in points],
    }, f)
with open(args.out + ".bin", "wb") as f:
    f.write(bytes(v & 0xFF for v in last.data))
