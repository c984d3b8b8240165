# A lifecycle transition asked of a managed node (the servo of a run), as in ROS 2 managed
# nodes. Sent on /dem/<run>/servo_lifecycle; every servo of the run receives it and acts only if
# node_name is its own. The servo answers on /dem/<run>/events with an Event of code
# EVENT_ACCEPTED or EVENT_REFUSED whose text names the node and the sequence number.

uint8 TRANSITION_DEACTIVATE_AT_STEP=1
uint8 TRANSITION_SHUTDOWN=2

# Event codes (dem_msgs/Event code) of the servo's answer.
uint32 EVENT_ACCEPTED=16
uint32 EVENT_REFUSED=17

# When it was sent; header.step is the latest step the sender knew of (0 if none).
dem_msgs/Header header
# iceoryx2 node name of the target servo; 1 to 64 bytes of UTF-8.
string node_name
# TRANSITION_DEACTIVATE_AT_STEP: answer no boundary at or after at_step (refused if the
# boundary at_step was already answered); TRANSITION_SHUTDOWN: stop now.
uint8 transition
# The control boundary (engine step) of a deactivation; ignored (send 0) for a shutdown.
uint64 at_step
# Sequence number chosen by the sender; the answer carries it, a repeat is answered again.
uint64 sequence
