# Wang et al.'s dueling head on dense ReLU layers: Q = V(s) + A(s, a) - mean_a A(s, a) (engine=torch)
_target_: src.engine.networks.Dueling
hidden_sizes: [16, 16]
