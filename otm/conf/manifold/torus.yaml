# Flat torus T^dim = product of dim circles.
name: torus
dim: 2
