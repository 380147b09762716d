# @package _global_
# The former name of env=two_routes: older command lines compose the same config (with a notice).
defaults:
  - two_routes
