# Boltzmann-rational IRL (Ramachandran & Amir 2007's likelihood): pi(a|s) ∝ exp Q*(s, a) with
# the hard backup, so nothing is credited that the planner does not collect (docs/method.md).
defaults:
  - /schema/irl/boltzmann@_here_
  - _self_
name: boltzmann
gamma: 1.0          # discount of the backup AND of the feature counts
tau: 0.01           # temperature of the backup's log-sum-exp (-> 0: the hard max; keeps it smooth)
iterations: 1000    # L-BFGS steps at most; the stopping rule below usually ends sooner
tolerance: 1.0e-4   # converged once ||gradient of the penalised negative log-likelihood||_2 <= this
anchor: null        # true: the task's true reward is a feature outside the penalty, which then pulls
                    # the user's reward towards a multiple of it (a preference deviates from it), not
                    # 0; null: true where the true reward is paid on arrival, false per transition
l2: null            # L2 penalty on the weights; null: chosen from l2_grid by held-out likelihood
l2_grid: [1.0, 0.1, 0.01, 0.001, 1.0e-4, 1.0e-5, 1.0e-6]  # walked strongest first, stopping at the
                    # first decline: the weak end is fitted only while the held-out score still rises
folds: 5            # cross-validation folds over the demonstrations (demo i in fold i % folds)
selection: auto     # how l2=null scores the penalties: ic (an information criterion, one fit each),
                    # cv (folds), auto (ic up to 256 weights: a Hessian costs a pass per weight)
absorbing: zero     # terminals absorb at value 0 (the only model: ending is valued as the user values it)
user_policy: greedy # the hard planner: the fitted model's most likely action as tau -> 0
planner_gamma: 1.0
seed: 0
