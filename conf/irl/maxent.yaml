# Linear MaxEnt IRL (Ziebart 2008), exact soft value iteration + visitation, Adam.
name: maxent
gamma: 1.0          # discount of soft planning AND of the visitation counts
iterations: 100     # early stopping: see README (EVD is best after ~100-300 steps)
lr: 0.1
l2: 0.0
planner_gamma: 1.0  # the user policy is optimal for the recovered reward under this discount
