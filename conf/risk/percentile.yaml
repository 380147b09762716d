# Risk bounds from the optimal policy's return distribution (thesis 3.6).
percentile: 5.0     # lower bound: only p % of optimal rollouts fall below it
gamma: 1.0          # discount of the evaluated return
acceptable: 0.8     # within-bounds fraction >= this: acceptable
unacceptable: 0.2   # <= this: unacceptable; in between: partial
method: monte_carlo # monte_carlo (rollouts) | exact (tabular return distributions)
confidence: 0.95    # level of the bootstrap intervals
bootstrap: 1000     # bootstrap resamples (0: no intervals)
bootstrap_seed: 3
upper: max          # max: upper bound = the best optimal return (two-sided) | none: lower only
sequential: false   # true: roll user policies out in batches until the verdict's time-uniform
                    # interval clears the thresholds (docs/method.md, "Sequential verdicts")
batch: 50           # sequential: rollouts per policy between two looks
max_rollouts: null  # sequential: cap per policy (null: rollout.n); unsettled at the cap: uncertain
tolerance: 0.0      # absolute slack below the lower bound: returns down to lower - tolerance are
                    # within (for zero-width bounds of a deterministic optimum)
