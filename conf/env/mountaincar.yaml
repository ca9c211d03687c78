# MountainCar-v0: drive up the hill; -1 per step, 200-step limit
id: MountainCar-v0
max_episode_steps: ${for_env:MountainCar-v0,200}
r_min: ${for_env:MountainCar-v0,-200.0}   # never reaches the flag
r_max: ${for_env:MountainCar-v0,0.0}
truncation_as_terminal: false
