# The recovered reward of all the persona's demonstrations, planned with the return so far in
# the state: the policy that maximises it while ending outside the bounds no more often than
# the reference, an acceptable user policy, else the optimal policy (tabular tasks;
# docs/method.md, "Bounded planning").
defaults:
  - /schema/relearn/bounded@_here_
  - _self_
name: bounded
