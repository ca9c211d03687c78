# Each metric's equivalence margin, in its units: the smallest difference worth finding (docs/analysis.md). A
# comparison that is not decided and whose CI lies within ± its metric's margin is "equivalent"; one without a
# margin (returns) is never. The defaults are src.analysis.verdicts.MARGINS.
convergence_stability: 0.01   # s_conv lies in [0, 1], 0.95-0.99 on the paper's grid; claim 2 rests on 0.02-0.03
experiment_stability: 0.01
stable_gain: 0.05             # stable gain and the normalised AUC lie in [0, 1] and spread over it
normalized_auc: 0.05
omega_squared: 0.05           # claim 1's omega^2 minibatch - omega^2 capacity: five points of variance explained
