# @package _global_
# scale=full (the default) on env=highway. A preset comes after config.yaml's own values in the
# defaults list, so these win over them (an env file's global values do not: _self_ follows it).
rollout:
  n: 1000          # optimal rollouts (the bounds) and the oracle's: the 5th percentile of a sparse
                   # tail needs this many for its interval to settle a crasher (docs/results.md)
risk:
  sequential: true # user and re-learned policies: batches until the verdict settles
  batch: 50        # rollouts per look (10 chunks of 5 episodes over the worker processes)
  max_rollouts: 2000  # a within fraction near a threshold needs more than 500 to settle
