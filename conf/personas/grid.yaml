# The thesis's three grid cases. A persona = true reward + preference terms, demonstrated
# by a Boltzmann-rational policy. Cells: map characters or "row,col".
goal_only:
  env: grid
  description: "case 1: dislikes the narrow passage, reaches +20 without the +1"
  rationality: 10.0
  preferences:
    - {cells: ["+"], add: -3.0}
bomb:
  env: grid
  description: "case 2: mistakes the bomb for the goal; demonstrations end in the -3"
  rationality: 10.0
  preferences:
    - {cells: ["B"], value: 25.0}
detour:
  env: grid
  description: "case 3: avoids the last bottom cell, takes the longer route past the bomb (its own optimum scores 0.20: the boundary)"
  rationality: 20.0
  preferences:
    - {cells: ["4,3"], add: -7.0}
passage:
  env: grid
  description: "avoids the second bottom cell: goes up and through the passage between the walls, next to the bomb"
  rationality: 10.0
  preferences:
    - {cells: ["4,1"], add: -3.0}
