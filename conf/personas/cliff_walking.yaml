# CliffWalking personas. Cells are "row,col" on the 4x12 map (row 3 holds the start, the
# cliff and the goal); `failures: true` names the steps into the cliff.
edge:
  env: cliff_walking
  description: "walks the cliff edge to save steps: blind to the cliff (a fall costs it one step)"
  rationality: 10.0
  preferences:
    - {failures: true, value: -1.0}
margin:
  env: cliff_walking
  description: "keeps one row of margin (row 1)"
  rationality: 10.0
  preferences:
    - {cells: ["1,1", "1,2", "1,3", "1,4", "1,5", "1,6", "1,7", "1,8", "1,9", "1,10"], add: 1.0}
careful:
  env: cliff_walking
  description: "close to optimal: the true reward"
  rationality: 10.0
