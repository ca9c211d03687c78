# The paper's network (section 5.1): 4 -> 16 relu -> 16 relu -> 2 linear
_target_: src.engine.networks.MLP
hidden_sizes: [16, 16]
