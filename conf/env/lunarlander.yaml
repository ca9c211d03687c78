# LunarLander-v3 (Box2D: pip install -e '.[box2d]'); 1000-step limit
id: LunarLander-v3
max_episode_steps: ${for_env:LunarLander-v3,1000}
# Its shaped reward has no hard bounds; these cover every return seen here (random play: -660 to 40, solved:
# 200). An episode outside them is clipped for the stability metrics and counted (episodes_out_of_bounds).
r_min: ${for_env:LunarLander-v3,-1000.0}
r_max: ${for_env:LunarLander-v3,350.0}
truncation_as_terminal: false
