# CartPole-v1: the same task with a 500-step limit
id: CartPole-v1
max_episode_steps: ${for_env:CartPole-v1,500}
r_min: ${for_env:CartPole-v1,0.0}   # +1 per step
r_max: ${for_env:CartPole-v1,500.0}
truncation_as_terminal: false
