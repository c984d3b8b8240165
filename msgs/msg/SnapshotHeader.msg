# Header of a particle or contact snapshot; on shared memory it is the user header of the slice
# of ParticleRecord or ContactRecord that follows.

uint32 KIND_PARTICLES=1
uint32 KIND_CONTACTS=2

dem_msgs/Header header
# Cell matrix H, row-major [H11, H12, H21, H22]; its columns are the cell vectors. Length (d).
float64[4] cell_matrix
# Number of records in the snapshot.
uint32 count
# What the records are: KIND_PARTICLES or KIND_CONTACTS.
uint32 kind
