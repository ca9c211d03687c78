# MountainCar-v0: drive up the hill; -1 per step, 200-step limit
id: MountainCar-v0
max_episode_steps: 200
r_min: -200.0                   # never reaches the flag
r_max: 0.0
truncation_as_terminal: false
