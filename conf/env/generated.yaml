# @package _global_
# A procedurally generated grid (docs/tasks.md): the map is drawn from the densities and the
# seed below; personas are rules over cell types, so they apply to every draw.
defaults:
  - override /personas: generated

env:
  name: generated
  kind: grid
  generate:
    rows: 20              # cells
    cols: null            # null: square
    wall: 0.10            # share of cells that are walls
    lava: 0.10            # share of lava cells (-1 on arrival, not terminal)
    bomb: 0.03            # share of bombs (-3, terminal)
    seed: 0               # seed of the draw (a map is redrawn until start and goal are joined)
  map: []                 # drawn from generate
  legend:
    ".": {}
    S: {start: true}
    G: {reward: 20.0, terminal: true}
    B: {reward: -3.0, terminal: true}
    L: {reward: -1.0}
    W: {wall: true}
  step_penalty: null      # null: -3 / (rows + cols), the 5x5 grid's -0.3 scaled to the map
  slip: 0.2
  horizon: null           # null: 4 x max(rows, cols) steps
  features: type+near     # per cell type and per type next door: spans the personas' rules
