# PyTorch over stacked per-agent parameters (vmap): any network module, on CPU or GPU
name: torch
device: auto    # cpu, cuda, cuda:1, ...; auto: cuda where a GPU is at hand, else cpu
