# CartPole-v0, the paper's env (gymnasium's CartPole with a 200-step limit)
id: CartPole-v0
max_episode_steps: 200          # the episode limit (null: the env's registered one)
r_min: 0.0                      # the paper's return bounds (eqs. 5 and 8): +1 per step
r_max: 200.0
truncation_as_terminal: false   # true: no bootstrap at the time limit, as old gym code did
