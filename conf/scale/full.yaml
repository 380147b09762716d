# @package _global_
# Full scale: the values in the other groups stand.
