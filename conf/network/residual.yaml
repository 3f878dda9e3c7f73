# Embedding input layer -> width -> residual blocks -> phi (scalar) / U (Lie-algebra element).
width: 32
blocks: 2
activation: celu
zero_init: false      # true: phi and U start at 0 (the identity map)
input_gain: 5.0       # the embedding is multiplied by this before the first layer (see README)
