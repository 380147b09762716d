# Re-learning after filtering (today's remedy): MaxEnt IRL on the kept demonstrations.
name: filter
