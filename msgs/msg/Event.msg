# A log or event message of a node (servo lost, servo attached, swap at a step, ...).

# Severity levels, as in rcl_interfaces/msg/Log.
uint8 DEBUG=10
uint8 INFO=20
uint8 WARN=30
uint8 ERROR=40
uint8 FATAL=50

# Event codes with a fixed meaning; other codes are free for nodes to use.
uint32 CODE_GENERIC=0
uint32 CODE_SERVO_LOST=1
uint32 CODE_SERVO_ATTACHED=2
uint32 CODE_SERVO_SWAPPED=3
uint32 CODE_BLOW_UP=4
uint32 CODE_JOB=5

# When, and at which step, the event happened.
dem_msgs/Header header
# One of the severity levels above.
uint8 severity
# What happened: a CODE_ constant or a node-specific code.
uint32 code
# Human-readable text; at most 256 bytes of UTF-8.
string text
