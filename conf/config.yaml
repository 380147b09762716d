# tiebreak: the defaults list first (lightning-hydra-template style); each group has a folder.
defaults:
  - tiebreak_schema        # structured-config schema (tiebreak/config.py): types every key
  - learner: auto           # auto: the method's default for the task (docs/method.md, "Defaults")
  - irl: auto
  - risk: percentile
  - relearn: auto           # auto | filter | ties | bounded | segments | prior | failures
  - runner: local          # local (process pool) | ray: where simulator episodes run
  - personas: grid
  - env: grid              # after personas: an env file selects its personas
  - _self_
  - scale: full            # after _self_: a scale preset overrides the values here
  - optional preset: ${env}_${scale}   # env-specific scale values (preset/highway_smoke.yaml)
  - optional learner_preset: ${learner}_${scale}   # learner-specific ones (qlearning_smoke)
  - optional irl_preset: ${env}_${irl}_${scale}   # env- and IRL-specific ones (highway_sampled_smoke)
  - override hydra/job_logging: disabled

seed: 0                    # seed of the learner
profile: default           # which rules resolve the auto groups: default | thesis (+experiment=thesis)
demos:
  n: 20                    # demonstrations per persona
  seed: 2                  # docs/results.md: findings over seeds 0-9
  keyboard_persona: human  # record-keyboard saves to <artifacts.root>/keyboard/<name>
  minari_root: null        # where personas' `minari:` datasets live (null: MINARI_DATASETS_PATH)
rollout:
  n: 10000                 # rollouts per policy
  seed: 2
artifacts:
  root: outputs            # content-addressed artifact store (relative to the working dir)
  lock_timeout: null       # s to wait for another run computing the same artifact (null: wait)
limits:
  memory_gb: null          # refuse a run estimated to need more memory (null: 80 % of the RAM)
plots: true               # draw figures after evaluate (their own artifact: nothing recomputed)
sweep:                     # cost-sweep: the costs δ of env.cost (thesis 3.2)
  costs: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2]
  persona: null            # the persona to track (null: the first)

hydra:
  output_subdir: null      # artifacts carry their own manifests; no .hydra/ per run
  run:
    dir: .
  sweep:
    dir: ${artifacts.root}/sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
