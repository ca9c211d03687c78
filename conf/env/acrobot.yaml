# Acrobot-v1: swing the tip above the bar; -1 per step until then, 500-step limit
id: Acrobot-v1
max_episode_steps: ${for_env:Acrobot-v1,500}
r_min: ${for_env:Acrobot-v1,-500.0}   # never reaches the goal
r_max: ${for_env:Acrobot-v1,0.0}
truncation_as_terminal: false
