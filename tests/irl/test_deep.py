import pytest

from tests.conftest import tiny_mdp
from tiebreak.demos.personas import Persona
from tiebreak.irl.deep import deep_maxent_irl, demo_visitation, dual_objective, make_network
from tiebreak.irl.soft_planner import SoftPlanner
from tiebreak.mdp import expected_return, finite_horizon_vi, greedy_policy

torch = pytest.importorskip("torch")


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_backprop_matches_finite_differences(gamma):
    m = tiny_mdp(4, S=6, A=3, H=5, F=3)
    demos = Persona("d", 2.0, ()).demonstrate(m, m.rewards, 30, seed=0)
    D = demo_visitation(m.n_states, demos, gamma)
    net = make_network(3, (4,), seed=0)
    phi = torch.as_tensor(m.features, dtype=torch.float64)
    mask = torch.ones(m.n_states, dtype=torch.float64)
    mask[m.sink] = 0.0
    r = net(phi).squeeze(-1) * mask
    _, visits = SoftPlanner(m.transitions, m.terminal, m.start, m.horizon, gamma)(
        r.detach().numpy())
    net.zero_grad()
    r.backward(torch.as_tensor(visits - D))
    params = list(net.parameters())
    eps = 1e-6
    for p in params:
        flat = p.data.view(-1)
        for i in range(min(flat.numel(), 4)):
            old = flat[i].item()
            flat[i] = old + eps
            up = dual_objective(m, net, D, gamma)
            flat[i] = old - eps
            down = dual_objective(m, net, D, gamma)
            flat[i] = old
            assert abs((up - down) / (2 * eps) - p.grad.view(-1)[i].item()) < 1e-5


def test_deep_irl_recovers_an_expert(grid_mdp):
    m = grid_mdp
    demos = Persona("expert", 20.0, ()).demonstrate(m, m.rewards, 100, seed=0)
    res = deep_maxent_irl(m, demos, 1.0, hidden=(32,), iterations=300, lr=0.05, seed=0)
    assert res.loss[res.best_iteration] <= res.loss[0]
    _, Qu = finite_horizon_vi(m, res.rewards)
    _, Qo = finite_horizon_vi(m)
    evd = expected_return(m, greedy_policy(Qo)) - expected_return(m, greedy_policy(Qu))
    assert evd < 0.5
    assert res.rewards[m.sink] == 0.0
