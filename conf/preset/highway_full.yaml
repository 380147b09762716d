# @package _global_
# scale=full (the default) on env=highway. A preset comes after config.yaml's own values in the
# defaults list, so these win over them (an env file's global values do not: _self_ follows it).
rollout:
  n: 1000          # optimal rollouts (the bounds) and the oracle's: 500 left the 5th percentile's
                   # interval [-0.3, 4.0] on a sparse tail, too wide to settle a crasher whose user
                   # policy, like its driver, ends within the bounds in 7-9 % of episodes
risk:
  sequential: true # user and re-learned policies: batches until the verdict settles
  batch: 50        # rollouts per look (10 chunks of 5 episodes over the worker processes)
  max_rollouts: 2000  # a within fraction near a threshold needs more than 500 to settle
                      # (docs/results.md: aggressive, 0.27, settles partial after 750)
