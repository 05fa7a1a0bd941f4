size: 1000000              # transitions (5e5 for residual runs)
batch_size: 256
