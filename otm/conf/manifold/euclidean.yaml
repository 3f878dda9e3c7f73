# Euclidean R^dim (Brenier's theorem: the reference case).
name: euclidean
dim: 1
