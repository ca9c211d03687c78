# @package _global_
# The paper's study: 19 replay capacities x 4 minibatch sizes x 10 seeds = 760 jobs.
#   python -m src.train experiment=paper_grid
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      replay.capacity: range(50,1000,50)
      agent.batch_size: 10,50,100,150
      seed: range(10)

mlflow:
  log_curve_png: false   # 760 figures would cost a minute; the sweep report draws the seeds' curves
  log_agent: false       # mlflow.log_agent=true keeps each job's network (README: its cost)
