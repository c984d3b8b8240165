# One disk of a particle snapshot.

# Physical position (x, y) = H s, length (d).
float64 x
float64 y
# Fluctuating velocity v' (velocity minus the affine field L x), length/t0.
float64 vx
float64 vy
# Angular velocity, rad/t0, counter-clockwise positive.
float64 omega
# Radius, length (d) (> 0).
float64 radius
# Mass per unit thickness (areal density x disk area), the scene's mass unit (> 0).
float64 mass
# Net force on the disk, force per unit length of disk (units of P d).
float64 fx
float64 fy
# Net torque on the disk, units of P d^2, counter-clockwise positive.
float64 torque
