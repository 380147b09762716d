# Linear MaxEnt IRL (Ziebart 2008), exact soft value iteration + visitation; docs/method.md.
defaults:
  - /schema/irl/maxent@_here_
  - _self_
name: maxent
gamma: 1.0          # discount of soft planning AND of the visitation counts
optimizer: newton   # newton (exact Hessian, BFGS-updated; L-BFGS above 20 features) | lbfgs | adam
iterations: 1000    # optimiser steps at most; the stopping rule below usually ends sooner
tolerance: 1.0e-4   # converged once ||gradient of the regularised dual||_2 <= tolerance
lr: 0.1             # Adam's step size (optimizer=adam)
l2: null            # L2 penalty on the weights; null: chosen from l2_grid by held-out likelihood
l2_grid: [1.0, 0.1, 0.01, 0.001]
folds: 5            # cross-validation folds over the demonstrations (demo i in fold i % folds)
absorbing: zero     # zero: terminals absorb at value 0 | learned: the sink's reward is learned
user_policy: mode   # mode: the fitted MaxEnt model's most likely action | greedy: hard planner
planner_gamma: 1.0  # the user policy plans for the recovered reward under this discount
seed: 0             # seeds highway's background samples
