"""Figures read as they should: a diverging scale centred at 0, the optimiser's own step on
the IRL curve's axis, layer titles that say what a layer is."""

import numpy as np
from omegaconf import OmegaConf

from tiebreak.evaluation import plots


def test_a_diverging_scale_is_centred_at_zero():
    fig = plots.grid_heatmaps([np.array([[0.5, -2.0], [np.nan, 1.0]])], ["r"], None, "t",
                              cmap="RdBu_r")
    lo, hi = fig.axes[0].images[0].get_clim()
    assert (lo, hi) == (-2.0, 2.0)
    fig = plots.grid_heatmaps([np.array([[0.5, 3.0]])], ["v"], None, "t", cmap="magma")
    assert fig.axes[0].images[0].get_clim() == (0.5, 3.0)


def test_the_irl_curve_is_plotted_against_its_optimisers_step():
    from tiebreak.irl.curves import curve_axes as irl_axes

    assert irl_axes(OmegaConf.create({"name": "boltzmann"}))[1] == "L-BFGS iteration"
    assert irl_axes(OmegaConf.create({"name": "maxent", "optimizer": "newton"}))[1] == (
        "Newton step")
    assert irl_axes(OmegaConf.create({"name": "deep_maxent"}))[1] == "Adam step"
    assert irl_axes(OmegaConf.create({"name": "choice"}))[1] == "L-BFGS iteration"
    fig = plots.irl_curves({"a": (np.arange(3.0), np.ones(3))}, "objective", "Newton step")
    assert fig.axes[0].get_xlabel() == "Newton step"
    from tiebreak.api import compose
    from tiebreak.pipeline import Context

    # highway's irl=sampled is a MaxEnt objective of its own, fitted by Adam steps
    task = Context(compose(["env=highway", "scale=smoke", "irl=sampled"])).task
    assert task.irl_curve() == ("sample-based MaxEnt IRL: objective", "Adam step")


def test_grid_layers_say_what_was_collected(tmp_path):
    from tiebreak.api import compose
    from tiebreak.pipeline import Context

    task = Context(compose([f"artifacts.root={tmp_path}"])).task
    assert task.layer_title(0) == "layer 0: no one-shot cell collected"
    assert task.layer_title(3) == "layer 3: one-shot cell 1, 2 collected"


def test_every_user_policy_against_the_optimal_one_in_one_figure():
    """The thesis's Figure 5.5: the users' return densities beside the optimal one's, with the
    bounds, each user labelled with its verdict."""
    from tiebreak.evaluation.risk import Bounds

    rng = np.random.default_rng(0)
    opt = rng.normal(10, 1, 500)
    users = {"crasher": (rng.normal(-5, 2, 300), "unacceptable 0.00"),
             "aggressive": (rng.normal(8, 3, 300), "partial 0.55"), "none": (np.zeros(0), "–")}
    fig = plots.user_returns(opt, users, Bounds(8.4, 13.0, 5.0, 1.6, 10.0))
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels[:2] == ["risk bounds", "optimal"]
    assert "crasher: unacceptable 0.00" in labels and "aggressive: partial 0.55" in labels
