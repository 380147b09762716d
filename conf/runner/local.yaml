# Simulator episodes on a local process pool (tiebreak/runners.py). Tabular tasks roll out
# vectorized in one process and use no runner. Results do not depend on the runner.
name: local
workers: null     # processes for episodes, threads for IRL (folds or personas; null: the CPU count)
chunk: 5          # episodes per task sent to a worker
address: null     # (ray only)
num_cpus: null    # (ray only)
object_store_mb: null  # (ray only)
