# @package _global_
# scale=full (the default) on env=highway. A preset comes after config.yaml's own values in the
# defaults list, so these win over them (an env file's global values do not: _self_ follows it).
rollout:
  n: 500           # rollouts per policy (the issue's default; the grid's 10,000 are cheap)
