# @package _global_
# An Optuna study for agents that are stable *and* learn:
#   python -m src.train -m hparams_search=stability
# Running the same command again resumes the study and adds n_trials more.
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/sweeper/sampler: tpe    # seed 0 (+ each further worker's index); or random, nsga2, cmaes,
                                            # gp, qmc, grid; any Optuna sampler by hydra.sweeper.sampler._target_
  - override /hydra/sweeper/pruner: median  # n_startup_trials 5; or none, percentile, hyperband,
                                            # successive_halving, threshold (scalar mode only)

hydra:
  mode: MULTIRUN
  sweeper:
    n_trials: 20
    trials_per_batch: 10          # trials asked at once, trained together as one population
    seeds_per_trial: 10
    storage: null                 # null: sqlite:///./mlruns/optuna.db (the working folder)
    study_name: stability
    mode: scalar                  # scalar: weighted mean of `weights`; multi: one objective per `directions` entry
    # Stability alone rewards flat curves (a curve that never learns is "stable"). The default objective is
    # learning-aware: stable gain = max(0, net gain) x s_conv (src.analysis.metrics.stable_gain), 0 for a curve that
    # ends no higher than it began however smooth. docs/beyond.md compares it with the previous default,
    # {convergence_stability: 1, experiment_stability: 1, normalized_auc: 1}, on two 40-trial studies.
    weights:
      stable_gain: 1.0
    directions:
      convergence_stability: maximize
      experiment_stability: maximize
      normalized_auc: maximize
    prune_every: 10               # report the intermediate objective every 10 episodes
    params:
      replay.capacity: range(50,1000,50)
      agent.batch_size: choice(10,50,100,150)
      agent.lr: tag(log, interval(0.0001, 0.01))
      agent.gamma: interval(0.9, 0.999)
      agent.target_sync_episodes: choice(1,5,10,20)
      exploration.schedule: choice(exponential,linear)
      agent.network.hidden_sizes: choice([16,16],[32,32],[64,64])

mlflow:
  log_curve_png: false
  resume: false               # each run of this command is a new MLflow sweep run (one per worker); the study resumes
