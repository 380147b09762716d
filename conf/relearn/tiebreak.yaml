# The former name of relearn=ties: older command lines compose the same config (with a notice).
defaults:
  - ties
