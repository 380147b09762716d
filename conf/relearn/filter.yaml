# Re-learning after filtering (today's remedy): MaxEnt IRL on the kept demonstrations.
defaults:
  - /schema/relearn/filter@_here_
  - _self_
name: filter
