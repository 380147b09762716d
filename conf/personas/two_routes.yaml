# A user who always prefers shop B (route B), whatever it costs within the sweep.
prefers_b:
  env: grid
  description: "prefers the coffee shop on route B (a calm morning)"
  rationality: 20.0
  preferences:
    - {cells: ["b"], add: 10.0}
