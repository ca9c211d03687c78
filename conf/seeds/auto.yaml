# @package _global_
# Seeds in batches until every verdict is decided (hydra/sweeper=seeds, docs/seeds_auto.md):
#   python -m src.train experiment=paper_grid seeds=auto
# The grid at seeds 0-9, then 10-19, ... up to the cap; after each batch every verdict of the report is looked at
# again (AdaStop; group-sequential t-tests), at a family-wise error rate alpha over every verdict and every look.
# A rerun of the same command resumes the same sweep: no finished job is trained again.
defaults:
  - override /hydra/sweeper: seeds

hydra:
  mode: MULTIRUN
  sweeper:
    seeds:
      batch: 10                  # seeds added at each look
      cap: 100                   # seeds at most (a multiple of batch)
      alpha: 0.05                # family-wise error rate over every verdict and every look
      spending: obrien_fleming   # of the t-tests' looks: obrien_fleming, pocock or bonferroni (alpha / K per look)
      permutations: 10000        # AdaStop's B
      seed: 0                    # of AdaStop's permutations
