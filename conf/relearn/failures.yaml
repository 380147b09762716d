# IRL from failure (Shiarlis, Messias & Whiteson 2016) as a likelihood contrast: the removed
# demonstrations are negative evidence, weighted by c (docs/method.md).
defaults:
  - /schema/relearn/failures@_here_
  - _self_
name: failures
weight: 0.5           # c in [0, 1): maximise log p(kept) - c log p(removed)
