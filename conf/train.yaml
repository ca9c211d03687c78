# Double DQN on CartPole-v0 as in Witte's paper; every default is the paper's value
# or, where the paper used Keras and says nothing more, Keras' default.
defaults:
  - train_schema            # the structured-config schema (src/config/schema.py): every key typed
  - env: cartpole
  - agent: ddqn
  - replay: uniform
  - exploration: boltzmann
  - engine: auto              # engine=native (the C kernels) | torch (PyTorch, any network, CPU or GPU)
  - mlflow: local
  - experiment: null          # presets, e.g. experiment=paper_grid
  - hparams_search: null      # searches, e.g. hparams_search=stability
  - seeds: null               # seeds=auto: seeds in batches until the paper's claims are decided (docs/seeds_auto.md)
  - margins@hydra.callbacks.sweep.margins: default   # the report's equivalence margins (conf/margins/default.yaml)
  - override hydra/launcher: population
  - _self_

seed: 0                 # seeds every random source: init, exploration, sampling, env resets

train:
  episodes: 50          # paper, table 1

hydra:
  job:
    chdir: false
  callbacks:
    sweep:                     # a multirun is one MLflow sweep run, with a setup report at the end
      _target_: src.sweep.SweepCallback
