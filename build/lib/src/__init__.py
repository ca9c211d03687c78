"""ddqn-stability: Double DQN stability studies after Witte's paper."""
