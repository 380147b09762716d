# Simulator episodes as Ray tasks (pip install 'tiebreak[ray]'); same seeds, same episodes as
# runner=local. docs/reference.md, "Runners".
name: ray
workers: null         # threads for IRL (folds or personas) on this machine (null: the CPU count)
chunk: 5              # episodes per Ray task
address: null         # null: start a local instance | auto: join this machine's cluster
                      # (`ray start`) | ray://host:10001: a remote cluster via Ray Client
num_cpus: null        # CPUs of a local instance (null: all)
object_store_mb: 256  # object store of a local instance, MiB
