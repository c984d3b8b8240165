# One contact of a contact-network snapshot, between disk i and the image of disk j.
# n = branch / |branch| points from i to j; t = (-n_y, n_x).

# Index of the first disk.
uint32 i
# Index of the second disk.
uint32 j
# Periodic image shift of j, in cell vectors: the contact is with j + shift[0] a1 + shift[1] a2.
int32[2] shift
# Branch vector l_ij from the centre of i to the centre of the image of j, length (d).
float64[2] branch
# Normal force, repulsive, force per unit length of disk (>= 0).
float64 normal_force
# Tangential force on j along t = (-n_y, n_x), force per unit length of disk.
float64 tangential_force
# Overlap r_i + r_j - |branch|, length (d) (>= 0).
float64 overlap
# True if the contact slides: |F_T| = mu F_N.
bool sliding
