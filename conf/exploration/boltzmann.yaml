kind: boltzmann             # softmax over Q / temperature
start: 10.0                 # temperature of the first episode, paper: [0.1, 10.0]
end: 0.1                    # temperature of the last episode
schedule: exponential       # or linear
