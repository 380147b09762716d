# seals CliffWorld7x4 personas. Cells are "row,col" on the 4x7 map (row 0 holds the start, the
# cliff and the goal) or "s<index>" (row * 7 + col); `failures: true` names the steps out of a
# cliff cell.
careful:
  env: seals_cliffworld
  description: "close to optimal: the true reward"
  rationality: 10.0
  preferences: []
edge:
  env: seals_cliffworld
  description: "blind to the cliff: a cliff cell costs it no more than a plain one"
  rationality: 10.0
  preferences:
    - {failures: true, value: -1.0}
