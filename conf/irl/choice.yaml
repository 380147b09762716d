# Boltzmann choice-model IRL over the planner's candidate actions (tiebreak/irl/choice.py;
# docs/method.md): every demonstrated decision replayed, every first action the planner would
# consider scored by the lookahead returns of the reward's terms, and the linear reward fitted
# by the conditional-logit likelihood of the actions taken. Needs a task with a lookahead
# planner (highway).
defaults:
  - /schema/irl/choice@_here_
  - _self_
name: choice
gamma: 1.0
iterations: 500     # L-BFGS steps at most per penalty
tolerance: 1.0e-6   # converged once the gradient's largest entry is at most this
anchor: true        # the true reward is a term outside the penalty: the penalty pulls the user's
                    # reward towards a multiple of it, and a preference is what the data add
l2: null            # L2 penalty on the standardised weights; null: chosen from l2_grid
l2_grid: [10.0, 1.0, 0.1, 0.01, 0.001]
selection: ic       # the information criterion (AIC, effective number of parameters)
user_policy: planner  # planner: the argmax planner for the recovered reward is the user
                      # policy judged | model: the fitted choice model, a ∝ exp(score(a))
planner_gamma: 1.0
seed: 0
