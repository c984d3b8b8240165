"""Reads an MCAP file with mcap_ros2 (an independent ROS 2 CDR decoder) and prints every
CellState as one JSON line: its topic, times, sequence and every field of the message."""

import json
import sys

from mcap_ros2.reader import read_ros2_messages

FLOAT_ARRAYS = ["cell_matrix", "stress", "strain", "log_strain", "velocity_gradient"]
SCALARS = [
    "max_unbalanced_force",
    "max_unbalanced_torque",
    "kinetic_energy",
    "elastic_energy",
    "coordination",
    "coordination_non_rattlers",
    "solid_fraction",
    "particles",
    "contacts",
]

for m in read_ros2_messages(sys.argv[1]):
    if m.schema.name != "dem_msgs/msg/CellState":
        continue
    r = m.ros_msg
    out = {
        "topic": m.channel.topic,
        "encoding": m.channel.message_encoding,
        "schema_encoding": m.schema.encoding,
        "log_time": m.log_time_ns,
        "publish_time": m.publish_time_ns,
        "sequence": m.sequence_count,
        "header": {
            "stamp_ns": r.header.stamp_ns,
            "step": r.header.step,
            "time": r.header.time,
        },
    }
    for f in FLOAT_ARRAYS:
        out[f] = [float(x) for x in getattr(r, f)]
    for f in SCALARS:
        out[f] = getattr(r, f)
    print(json.dumps(out))
