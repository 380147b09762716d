# FrozenLake personas (4x4 map; cells "row,col" or the map's own characters S F H G).
careful:
  env: frozen_lake
  description: "close to optimal: the true reward"
  rationality: 20.0
hasty:
  env: frozen_lake
  description: "in a hurry: every frozen step costs it, so it takes shorter, riskier paths"
  rationality: 20.0
  preferences:
    - {cells: ["F"], add: -0.05}
hole_blind:
  env: frozen_lake
  description: "does not see the holes: takes them for goals"
  rationality: 20.0
  preferences:
    - {cells: ["H"], value: 1.0}
