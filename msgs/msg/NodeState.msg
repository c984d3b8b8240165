# Heartbeat and lifecycle state of a node.

uint8 LIFECYCLE_UNCONFIGURED=0
uint8 LIFECYCLE_INACTIVE=1
uint8 LIFECYCLE_ACTIVE=2
uint8 LIFECYCLE_FINALIZED=3
uint8 LIFECYCLE_ERROR_PROCESSING=4

# Wall-clock time of the heartbeat, nanoseconds since the Unix epoch.
uint64 stamp_ns
# Heartbeat counter of this node, from 0.
uint64 sequence
# Operating-system process id of the node.
uint32 pid
# Primary state of the managed-node lifecycle: one of the LIFECYCLE_ constants.
uint8 lifecycle
# Name of the node; at most 64 bytes of UTF-8.
string node_name
