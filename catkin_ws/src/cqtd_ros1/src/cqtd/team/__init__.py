"""The two-robot team of SPEC section 2: geometry, kinematics, collisions, timing."""
