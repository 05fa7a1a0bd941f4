schedule: between_episodes # collect an episode while the car drives, then one gradient step per collected step
warmup_steps: 10000        # steps before learning starts (sac: uniform random actions; residual_sac: its untrained residual)
utd: 1
