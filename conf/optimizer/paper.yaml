# The paper's plain recipe: constant learning rate 1e-3, no averaging.
name: adam
lr: 1.0e-3
lr_final: 1.0e-3
schedule: constant
betas: [0.9, 0.999]
batch_size: 64
phi_batch_size: 0     # batch of the phi-step (0: batch_size)
inner_steps: 10
lipschitz_penalty: 0.0  # weight of E[relu(|grad phi| - diameter)^2] in the phi-step (0: off)
iterations: 5000
ema_decay: 0.0
average_from: 1.0
select_every: 0
select_from: 0.5
log_every: 50
