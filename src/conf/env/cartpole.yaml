id: CartPole-v0                 # 200-step limit, as in the paper
r_min: 0.0                      # the paper's return bounds (eqs. 5 and 8)
r_max: 200.0
truncation_as_terminal: false   # true: no bootstrap at the time limit, as old gym code did
