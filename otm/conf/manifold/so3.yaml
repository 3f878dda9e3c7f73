# SO(3) as rotation matrices, exp_R(R[w]x) = R e^[w]x, d = sqrt(2) |log(R^T R')|.
name: so3
