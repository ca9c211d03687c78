# The C kernels (src/engine/population.c), compiled for this machine on first use; agent/network=mlp only
name: native
device: cpu
