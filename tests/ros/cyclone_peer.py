"""An independent ROS 2 peer for the interoperability tests, on Eclipse Cyclone DDS: it
replays the /tf_static, /tf and /scan messages of a rosbag2 sqlite3 bag on the ROS 2 DDS
topics (rt/tf_static, rt/tf, rt/scan), reliable, and writes the last nav_msgs/OccupancyGrid
it receives on rt/map.

Loopback only (see ros_idl.loopback_config); every wait is bounded, so it ends by itself.

Usage: cyclone_peer.py --domain N --bag FILE.db3 --out PREFIX [--settle S] [--timeout S]
Writes PREFIX.json (the grid's metadata) and PREFIX.bin (its int8 cells); exits 1 when no
map came.
"""

import argparse
import json
import sqlite3
import sys
import time

import ros_idl as r

parser = argparse.ArgumentParser()
parser.add_argument("--domain", type=int, required=True)
parser.add_argument("--bag", required=True)
parser.add_argument("--out", required=True)
parser.add_argument("--settle", type=float, default=2.0,
                    help="seconds without a new map after the replay before taking the last one")
parser.add_argument("--timeout", type=float, default=60.0)
args = parser.parse_args()

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

started = time.monotonic()
domain = Domain(args.domain, r.loopback_config(args.domain))
participant = DomainParticipant(args.domain)


def qos(transient_local, depth):
    return Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.TransientLocal if transient_local else Policy.Durability.Volatile,
        Policy.History.KeepLast(depth),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )


topics = {
    "/tf_static": (r.TFMessage, qos(True, 100)),
    "/tf": (r.TFMessage, qos(False, 100)),
    "/scan": (r.LaserScan, qos(False, 1000)),
}
writers = {
    name: DataWriter(participant, Topic(participant, "rt" + name, kind, qos=q), qos=q)
    for name, (kind, q) in topics.items()
}
map_qos = qos(True, 1)
map_reader = DataReader(participant, Topic(participant, "rt/map", r.OccupancyGrid, qos=map_qos), qos=map_qos)
# A localizing node's corrections (map -> odom) come back on rt/tf, beside the replay's own.
tf_qos = qos(False, 100)
tf_reader = DataReader(participant, Topic(participant, "rt/tf", r.TFMessage, qos=tf_qos), qos=tf_qos)
corrections = []


def take_corrections():
    for message in tf_reader.take(N=100):
        for t in message.transforms:
            if t.header.frame_id == "map":
                v, q = t.transform.translation, t.transform.rotation
                corrections.append([t.child_frame_id, t.header.stamp.sec, t.header.stamp.nanosec,
                                    v.x, v.y, v.z, q.x, q.y, q.z, q.w])

# Wait for conegrid's readers before replaying, so nothing is published to no one.
while any(not w.get_matched_subscriptions() for w in writers.values()):
    if time.monotonic() - started > args.timeout:
        sys.exit("cyclone_peer: conegrid's subscriptions never matched")
    time.sleep(0.05)

bag = sqlite3.connect(args.bag)
ids = {name: i for i, name in bag.execute("select id, name from topics")}
wanted = {ids[name]: name for name in topics if name in ids}
rows = bag.execute("select topic_id, data from messages order by timestamp, id").fetchall()
sent = 0
for topic_id, data in rows:
    name = wanted.get(topic_id)
    if name is None:
        continue
    kind, _ = topics[name]
    writers[name].write(kind.deserialize(bytes(data)))
    sent += 1
    time.sleep(0.002)
    take_corrections()

# The node re-sends its map every publish period; only a new stamp (a new scan) is news.
last, last_at = None, time.monotonic()
while (last is None or time.monotonic() - last_at < args.settle) and \
        time.monotonic() - started < args.timeout:
    for sample in map_reader.take(N=10):
        if last is None or sample.header.stamp != last.header.stamp:
            last_at = time.monotonic()
            print(f"cyclone_peer: {last_at - started:.2f} s: map {sample.info.width} x "
                  f"{sample.info.height} stamped {sample.header.stamp.sec}.{sample.header.stamp.nanosec:09d}",
                  file=sys.stderr)
        last = sample
    take_corrections()
    time.sleep(0.02)
if last is None:
    sys.exit(f"cyclone_peer: sent {sent} messages, no map received on rt/map")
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
        "corrections": corrections,
    }, f)
with open(args.out + ".bin", "wb") as f:
    f.write(bytes(v & 0xFF for v in last.data))
