schedule: per_step         # one gradient step per environment step, inside the control loop
warmup_steps: 10000        # steps before learning starts (sac: uniform random actions; residual_sac: its untrained residual)
utd: 1                     # gradient steps per environment step
