# The paper's smaller variant: one residual block of width 32.
blocks: 1
