"""Opens a rosbag2 folder with rosbags (metadata.yaml + MCAP) and prints, as one JSON line,
its topics, types, counts, QoS and the decoded fields of the first CellState."""

import json
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader

bag = Path(sys.argv[1])
out = {"topics": {}, "first_cell_state": None, "count": 0}
with AnyReader([bag]) as reader:
    out["count"] = reader.message_count
    out["start"] = reader.start_time
    for c in reader.connections:
        qos = c.ext.offered_qos_profiles
        out["topics"][c.topic] = {
            "type": c.msgtype,
            "count": c.msgcount,
            "qos": [
                {
                    "history": q.history.name,
                    "depth": q.depth,
                    "reliability": q.reliability.name,
                    "durability": q.durability.name,
                }
                for q in qos
            ],
        }
    for conn, t, raw in reader.messages():
        if conn.msgtype == "dem_msgs/msg/CellState":
            msg = reader.deserialize(raw, conn.msgtype)
            out["first_cell_state"] = {
                "log_time": t,
                "stamp_ns": msg.header.stamp_ns,
                "stress": [float(x) for x in msg.stress],
                "contacts": int(msg.contacts),
            }
            break
print(json.dumps(out))
