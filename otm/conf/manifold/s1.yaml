# The circle S1: angles in [0, 2pi), exp(u) = theta + u mod 2pi.
name: s1
