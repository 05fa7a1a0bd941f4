schedule: per_step         # one gradient step per environment step, inside the control loop
warmup_steps: 10000        # random actions before learning starts
utd: 1                     # gradient steps per environment step
