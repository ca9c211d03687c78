capacity: 500               # FIFO replay memory, paper: 50, 100, ..., 950; filled before training
with_replacement: true      # as Stable-Baselines3; false: as random.sample, needs batch_size <= capacity
