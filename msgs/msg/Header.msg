# Stamp carried by every dem_msgs message: wall clock, engine step and simulation time.
#
# Units of the package: lengths in the mean disk diameter d, forces per unit length of disk,
# stresses in force/length, time in t0 = sqrt(m/P) (m the mass of a disk of diameter d, P the
# confining pressure). Stress and strain are compression positive; index 1 is x (lateral),
# index 2 is y (axial) and 12 is the tensor shear component (not the engineering shear).

# Wall-clock time of publication, nanoseconds since the Unix epoch.
uint64 stamp_ns
# Engine step counter: steps taken since the scene started.
uint64 step
# Simulation time, in units of t0 = sqrt(m/P).
float64 time
