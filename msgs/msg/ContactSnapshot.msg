# Snapshot of the force-carrying contact network.

dem_msgs/Header header
# Cell matrix H, row-major [H11, H12, H21, H22]; its columns are the cell vectors. Length (d).
float64[4] cell_matrix
# The contacts, in the engine's contact order.
dem_msgs/ContactRecord[] contacts
