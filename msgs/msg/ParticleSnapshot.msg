# Snapshot of every disk of the specimen.

dem_msgs/Header header
# Cell matrix H, row-major [H11, H12, H21, H22]; its columns are the cell vectors. Length (d).
float64[4] cell_matrix
# The disks, in the engine's particle order.
dem_msgs/ParticleRecord[] particles
