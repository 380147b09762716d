# Personas for generated maps, defined by rules over cell types (they hold on every draw).
careful:
  env: grid
  description: "the true reward, demonstrated by a Boltzmann-rational player"
  rationality: 10.0
  preferences: []
bomb_lover:
  env: grid
  description: "mistakes bombs for the goal"
  rationality: 10.0
  preferences:
    - {cells: ["B"], value: 25.0}
lava_edge:
  env: grid
  description: "likes walking next to lava (a slip lands in it)"
  rationality: 10.0
  preferences:
    - {cells: ["near:L"], add: 0.2}
