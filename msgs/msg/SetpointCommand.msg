# New targets for the stage a simulator runs (a set-point change while running). Sent on
# /dem/<run>/setpoint. The simulator applies them at the control boundary at_step (0: the next
# boundary; a step that is not a boundary: the first boundary after it), records the step, and
# answers on /dem/<run>/events with an Event of code EVENT_APPLIED (header.step: the step it
# took effect) or EVENT_REFUSED, whose text carries the sequence number. Only a one-stage run or
# a run_stage job takes set-points; probes, preparation and hold points refuse them.

uint8 MODE_STRAIN_RATE=0
uint8 MODE_STRESS=1

# Event codes (dem_msgs/Event code) of the simulator's answer.
uint32 EVENT_APPLIED=18
uint32 EVENT_REFUSED=19

# When it was sent; header.step is the latest step the sender knew of (0 if none).
dem_msgs/Header header
# Target per component [11, 22, 12]: strain rate (1/t0) where the mode is MODE_STRAIN_RATE,
# stress (force/length) where it is MODE_STRESS. Compression positive. Finite.
float64[3] targets
# The control boundary (engine step) from which the targets hold; 0: the next one.
uint64 at_step
# Sequence number chosen by the sender; the answer carries it.
uint64 sequence
# Control mode per component [11, 22, 12].
uint8[3] modes
