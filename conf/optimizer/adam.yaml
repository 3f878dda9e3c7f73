# otm's recipe: the paper's Adam settings with the learning rate decayed on a cosine to 1e-5.
name: adam
lr: 1.0e-3
lr_final: 1.0e-5
schedule: cosine      # constant | cosine | exponential
betas: [0.9, 0.999]
batch_size: 64
phi_batch_size: 1024  # batch of the phi-step (0: batch_size); measured, see README
inner_steps: 10       # U-steps per phi-step
lipschitz_penalty: 0.0  # weight of E[relu(|grad phi| - diameter)^2] in the phi-step (0: off)
iterations: 8000      # outer (phi) iterations
ema_decay: 0.0        # exponential averaging of phi and U weights for evaluation; 0 disables
average_from: 1.0     # uniform averaging of the iterates after this fraction of the run; 1 disables
select_every: 0       # >0: score held-out samples every this many iterations, keep the best (0: last iterate)
select_from: 0.5      # selection starts at this fraction of the run
log_every: 50
