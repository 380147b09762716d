# Re-learning after filtering (today's remedy): MaxEnt IRL on the kept demonstrations.
defaults:
  - schema_filter
  - _self_
name: filter
