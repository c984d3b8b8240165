# State of the bi-periodic cell after a step: geometry, stress, strain and equilibrium measures.
# Compression positive; index 1 = x (lateral), 2 = y (axial), 12 = tensor shear.

dem_msgs/Header header
# Cell matrix H, row-major [H11, H12, H21, H22]; its columns are the cell vectors. Length (d).
float64[4] cell_matrix
# Stress [s11, s22, s12] (Love-Weber), force/length, compression positive.
float64[3] stress
# Strain [e11, e22, e12] = -sym(H H_ref^-1 - I) relative to the start of the loading stage.
# Dimensionless, compression positive, e12 the tensor component.
float64[3] strain
# Accumulated logarithmic strain [e11, e22, e12]. Dimensionless, compression positive.
float64[3] log_strain
# Velocity gradient L = dH/dt H^-1, row-major [L11, L12, L21, L22], 1/t0.
# Extension positive: under a strain rate eps_dot (compression positive) L = -eps_dot.
float64[4] velocity_gradient
# Largest net force on a non-rattler, in units of P d (>= 0).
float64 max_unbalanced_force
# Largest net torque on a non-rattler, in units of P d^2 (>= 0).
float64 max_unbalanced_torque
# Fluctuating kinetic energy (translation + rotation), energy per unit thickness, P d^2 (>= 0).
float64 kinetic_energy
# Elastic energy stored in the contacts, energy per unit thickness, P d^2 (>= 0).
float64 elastic_energy
# Coordination number z = 2 contacts / particles (>= 0).
float64 coordination
# Coordination number z* of the non-rattlers (>= 0).
float64 coordination_non_rattlers
# Solid fraction: disk area / cell area (0..1).
float64 solid_fraction
# Number of particles.
uint32 particles
# Number of force-carrying contacts.
uint32 contacts
