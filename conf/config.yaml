# tiebreak: the defaults list first (lightning-hydra-template style); each group has a folder.
defaults:
  - tiebreak_schema        # structured-config schema (tiebreak/config.py): types every key
  - learner: qlearning
  - irl: maxent
  - risk: percentile
  - personas: grid
  - env: grid              # after learner/personas: an env may override their defaults
  - _self_
  - scale: full            # after _self_: a scale preset overrides the values here
  - optional preset: ${env}_${scale}   # env-specific scale values (preset/highway_smoke.yaml)
  - override hydra/job_logging: disabled

seed: 0                    # seed of the learner
demos:
  n: 20                    # demonstrations per persona
  seed: 2                  # see README: findings over seeds 0-9
rollout:
  n: 10000                 # rollouts per policy
  seed: 2
artifacts:
  root: outputs            # content-addressed artifact store (relative to the working dir)
plots: true

hydra:
  output_subdir: null      # artifacts carry their own manifests; no .hydra/ per run
  run:
    dir: .
  sweep:
    dir: ${artifacts.root}/sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
