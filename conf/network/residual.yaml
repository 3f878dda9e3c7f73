# Embedding input layer -> width -> residual blocks -> phi (scalar) / U (Lie-algebra element).
width: 32
blocks: 2
activation: celu
