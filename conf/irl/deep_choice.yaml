# Choice-model IRL with a network reward (tiebreak/irl/choice_deep.py; docs/method.md): the
# conditional logit of irl=choice over the planner's candidates, its hand-made features
# replaced by a sigmoid MLP of the observation after every lookahead decision (irl.inputs),
# beside the true reward and the lane-change indicator. Needs a task with a lookahead planner
# (highway).
defaults:
  - /schema/irl/deep_choice@_here_
  - _self_
name: deep_choice
gamma: 1.0
inputs: kinematics  # kinematics: highway-env's Kinematics observation (the ego's y, vx, vy;
                    # its 4 nearest vehicles' presence, relative x, y, vx, vy) | raw: gaps of
                    # every lane, speeds, heading error, crash (docs/results.md, "Fidelity
                    # over demo seeds")
iterations: 300     # Adam steps
lr: 0.01
hidden: [32]        # inputs -> 32 -> 1, a sigmoid between
weight_decay: 1.0e-3  # on the network's weights; the true reward's weight is the anchor
user_policy: planner  # planner: the argmax planner for the recovered reward | model: the fit
planner_gamma: 1.0
seed: 0
