# CartPole-v0, the paper's env (gymnasium's CartPole with a 200-step limit)
id: CartPole-v0
# ${for_env:ID,VALUE} is VALUE while env.id is ID: with env.id changed alone, the episode limit is the new env's
# registered one and the bounds are its own (or the run stops, naming env.r_min and env.r_max); a value set on
# the command line is kept as given
max_episode_steps: ${for_env:CartPole-v0,200}   # the episode limit (null: the env's registered one)
r_min: ${for_env:CartPole-v0,0.0}   # the paper's return bounds (eqs. 5 and 8): +1 per step
r_max: ${for_env:CartPole-v0,200.0}
truncation_as_terminal: false   # true: no bootstrap at the time limit, as old gym code did
