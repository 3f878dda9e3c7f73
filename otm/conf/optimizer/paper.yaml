# The paper's plain recipe: constant learning rate 1e-3, one batch size, no averaging, 5000 iterations.
name: adam
lr_final: 1.0e-3
schedule: constant
phi_batch_size: 0
iterations: 5000
