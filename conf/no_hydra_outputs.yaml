# @package _global_
# Hydra's settings for the commands that write only their own outputs (evaluate, report, reproduce, beyond):
# no outputs/<date>/ folder, no .hydra/ copy of the config and no log file; their logs go to stderr. A multirun
# (-m) still writes Hydra's multirun/<date>/multirun.yaml, as train's does.
defaults:
  - override /hydra/job_logging: stdout

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
  job_logging:
    handlers:
      console:
        stream: ext://sys.stderr
