# Command of the stress servo to the simulator: the strain rate to apply from a control boundary on.
# Compression positive; index 1 = x (lateral), 2 = y (axial), 12 = tensor shear.

uint8 MODE_STRAIN_RATE=0
uint8 MODE_STRESS=1

# The control boundary the command applies to: header.step is the step at which it takes effect.
dem_msgs/Header header
# Sequence number of the command, counted by the servo from 0.
uint64 sequence
# Registry name of the servo law that produced the command (e.g. "pi", "parrinello_rahman");
# at most 32 bytes of UTF-8.
string law
# Control mode per component [11, 22, 12]: MODE_STRAIN_RATE or MODE_STRESS.
uint8[3] modes
# Target per component: a strain rate (1/t0) where the mode is MODE_STRAIN_RATE, a stress
# (force/length) where it is MODE_STRESS. Compression positive.
float64[3] targets
# The law's output strain rate [eps_dot_11, eps_dot_22, eps_dot_12], 1/t0, compression positive.
float64[3] strain_rate
# Velocity gradient to apply, L = -strain_rate (symmetric), row-major [L11, L12, L21, L22], 1/t0.
float64[4] velocity_gradient
# The law's internal state after computing this command, per component [11, 22, 12], so that a
# replacement servo of the same law can take it over: for "pi" the integral of the stress error
# (force/length * t0), for "parrinello_rahman" the cell strain rate (1/t0). Finite.
float64[3] law_state
