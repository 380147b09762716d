# Linear MaxEnt IRL (Ziebart 2008), exact soft value iteration + visitation, Adam.
name: maxent
gamma: 1.0          # discount of soft planning AND of the visitation counts
iterations: 300     # Adam steps; early stopping (README: EVD and verdicts vs steps)
lr: 0.1
l2: 0.0
absorbing: zero     # zero: terminals absorb at value 0 | learned: the sink's reward is learned
tolerance: 0.0      # stop once ||gradient of the dual|| <= tolerance (0: run every iteration)
planner_gamma: 1.0  # the user policy is optimal for the recovered reward under this discount
seed: 0             # seeds highway's background samples
