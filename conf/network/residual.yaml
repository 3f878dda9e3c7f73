# Embedding input layer -> width -> residual blocks -> phi (scalar) / U (Lie-algebra element).
width: 32
blocks: 2
activation: celu
zero_init: false      # true: phi and U start at 0 (the identity map)
