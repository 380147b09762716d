"""One imitation (1.0.1) MCE IRL fit on arrays from bench/bench_peers.py, in the peer's own
virtual environment (it does not import tiebreak).

    .venv-peers/bin/python imitation_mce.py in.npz out.json fixed|default ITERATIONS

The MDP is handed over as it is: terminal states move to the zero-feature sink whatever the
action and the sink loops (imitation has no terminal states; the dynamics are the same). The
reward net is imitation's ``BasicRewardNet`` on the features with no hidden layer (a linear
reward plus a bias). The demonstrations' state occupancy counts ``s_0 .. s_H`` of each
demonstration (the padding after an early end is the sink), discounted by ``gamma``, averaged.
"""

from __future__ import annotations

import json
import resource
import sys
import time

import numpy as np
import torch as th
from imitation.algorithms import mce_irl
from imitation.rewards import reward_nets
from seals import base_envs


def main() -> None:
    inp, out, mode, fixed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    z = dict(np.load(inp))
    th.set_num_threads(1)
    P, phi, H, g = z["transitions"], z["features"], int(z["horizon"]), float(z["gamma"])
    env = base_envs.TabularModelPOMDP(transition_matrix=P, observation_matrix=phi.astype(
        np.float32), reward_matrix=np.zeros(len(P)), horizon=H,
        initial_state_dist=z["start"])
    states = z["demo_states"]  # [N, H + 1]
    om = np.zeros(len(P))
    disc = g ** np.arange(states.shape[1])
    np.add.at(om, states.ravel(), np.broadcast_to(disc, states.shape).ravel())
    om /= len(states)
    net = reward_nets.BasicRewardNet(env.observation_space, env.action_space, use_action=False,
                                     use_next_state=False, use_done=False, hid_sizes=[])
    kw = {"linf_eps": 0.0, "grad_l2_eps": 0.0} if mode == "fixed" else {}
    algo = mce_irl.MCEIRL(om, env, net, discount=g, log_interval=None,
                          rng=np.random.default_rng(0), **kw)
    steps = [0]
    step = algo._train_step

    def counted(*a, **k):
        steps[0] += 1
        return step(*a, **k)

    warm = mce_irl.MCEIRL(om, env, reward_nets.BasicRewardNet(
        env.observation_space, env.action_space, use_action=False, use_next_state=False,
        use_done=False, hid_sizes=[]), discount=g, log_interval=None,
        rng=np.random.default_rng(0))
    warm.train(max_iter=2)  # warm-up, as the tiebreak side's: imports and first allocations
    algo._train_step = counted
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    algo.train(max_iter=fixed if mode == "fixed" else 1000)
    seconds = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with th.no_grad():
        r = net(th.as_tensor(env.observation_matrix), None, None, None).squeeze().numpy()
    json.dump({"rewards": np.asarray(r, float).tolist(), "iterations": steps[0],
               "seconds": seconds, "ms_per_iteration": 1e3 * seconds / max(1, steps[0]),
               "peak_mb": (peak - base) / 1024}, open(out, "w"))


if __name__ == "__main__":
    main()
