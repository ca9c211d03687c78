kind: epsilon_greedy        # random action with probability epsilon, else greedy
start: 1.0                  # epsilon of the first episode
end: 0.01                   # epsilon of the last episode
schedule: linear            # or exponential
