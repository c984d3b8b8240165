# What the simulator sends the servo at every control boundary of the lock step: measured stress,
# targets, the length of the coming control period and the state handed over from the last
# applied command. Compression positive; index 1 = x (lateral), 2 = y (axial), 12 = tensor shear.

uint8 MODE_STRAIN_RATE=0
uint8 MODE_STRESS=1

# The control boundary: header.step is its step, header.time the simulation time (t0).
dem_msgs/Header header
# Duration of the coming control period, t0; finite and > 0.
float64 period
# Measured stress [s11, s22, s12], force/length, compression positive.
float64[3] stress
# Target per component: a strain rate (1/t0) where the mode is MODE_STRAIN_RATE, a stress
# (force/length) where it is MODE_STRESS. Compression positive.
float64[3] targets
# The law_state of the last ServoCommand the simulator applied (zeros if none), in that law's
# unit (force/length * t0 for "pi", 1/t0 for "parrinello_rahman").
float64[3] handover_state
# Boundaries published by this simulator run, counted from 0 (for duplicate detection).
uint64 sequence
# Control mode per component [11, 22, 12]: MODE_STRAIN_RATE or MODE_STRESS.
uint8[3] modes
# True if handover_state and handover_law are meaningful.
bool handover_valid
# Registry name of the servo law that produced handover_state (empty if none); at most 32 bytes
# of UTF-8.
string handover_law
