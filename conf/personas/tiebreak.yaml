# The former name of personas=two_routes: older command lines compose the same personas.
defaults:
  - two_routes
