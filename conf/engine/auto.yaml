# The C kernels where they build here and can train the network, else PyTorch (one log line says which ran;
# the run's engine.name param holds the engine that did)
name: auto
device: auto    # torch's device: cuda where a GPU is at hand, else cpu
