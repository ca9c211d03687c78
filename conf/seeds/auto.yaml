# @package _global_
# Seeds in batches until the paper's two claims are decided (hydra/sweeper=seeds, docs/seeds_auto.md):
#   python -m src.train experiment=paper_grid seeds=auto
# The grid at seeds 0-9, then 10-19, ... up to the cap; after each batch the claims are looked at again (repeated
# confidence bounds on the report's own statistics), at a family-wise error rate alpha over both and every look.
# A rerun of the same command resumes the same sweep: no finished job is trained again.
defaults:
  - override /hydra/sweeper: seeds

hydra:
  mode: MULTIRUN
  sweeper:
    seeds:
      batch: 10                  # seeds added at each look
      cap: 100                   # seeds at most (a multiple of batch)
      alpha: 0.05                # family-wise error rate over both claims and every look
      spending: pocock           # over the looks: pocock, obrien_fleming or bonferroni (alpha / K per look)
