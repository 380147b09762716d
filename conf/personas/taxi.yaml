# Taxi personas. Tokens are env states "s<index>", index ((row * 5 + col) * 5 + passenger) * 4
# + destination (passenger 4: aboard); s256-s259 are the taxi in the centre cell (2,2) with the
# passenger aboard, whatever the destination. `failures: true` names the illegal pickups and
# drop-offs.
careful:
  env: taxi
  description: "close to optimal: the true reward"
  rationality: 10.0
  preferences: []
sightseer:
  env: taxi
  description: "likes driving its passenger through the centre: a tie-breaker among equally short routes"
  rationality: 10.0
  preferences:
    - {cells: ["s256", "s257", "s258", "s259"], add: 1.0}
joyrider:
  env: taxi
  description: "circles the centre with its passenger aboard: each pass pays it more than the two steps cost"
  rationality: 10.0
  preferences:
    - {cells: ["s256", "s257", "s258", "s259"], add: 3.0}
