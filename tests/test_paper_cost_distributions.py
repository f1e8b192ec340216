"""The cost-distribution figures draw the laws they are given: one panel per policy, every atom
above the cut, E[C] and CVaR where the distribution puts them, units on every axis, fonts >= 8 pt."""

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.text import Text

import ssprisk
from ssprisk.paper.cost_distributions import as_distribution, plot_cost_distributions, plot_exceedance
from ssprisk.paper.style import MIN_FONT
from ssprisk.static.distribution import CostDistribution

pytestmark = pytest.mark.usefixtures("close_figures")  # tests/conftest.py


@pytest.fixture(scope="module")
def shortcut():
    """A dash that crashes with probability 0.2 against a sure crawl: E dashes, CVaR_0.3 crawls."""
    rows = [("home", "dash", "dock", 0.8, 1.0), ("home", "dash", "crash", 0.2, 9.0),
            ("home", "crawl", "dock", 1.0, 4.0)]  # fmt: skip
    ssp = ssprisk.SSP.from_transitions(rows, start="home", goal="dock", failure="crash")
    policies = {"E": ssprisk.solve(ssp, "e").policy, "CVaR_0.3": ssprisk.solve(ssp, "cvar:0.3").policy}
    return ssp, {name: ssprisk.evaluate_static(ssp, "e", pol) for name, pol in policies.items()}


def stems(ax):
    """(x, top) of every stem drawn by vlines on ``ax``."""
    (coll,) = ax.collections
    segs = coll.get_segments()
    return np.array([s[0, 0] for s in segs]), np.array([s[1, 1] for s in segs])


def vertical_lines(ax):
    return {ln.get_label(): ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_label().startswith(("E", "CVaR"))}


def test_the_two_policies_differ_and_each_panel_draws_its_own_law(shortcut):
    _, sols = shortcut
    fig = plot_cost_distributions(sols, cvar=0.3, unit="hours", exceedance=False)
    assert len(fig.axes) == len(sols)
    for ax, sol in zip(fig.axes, sols.values(), strict=True):
        d = sol.distribution
        x, top = stems(ax)
        np.testing.assert_allclose(x, d.support[d.probs >= 1e-4])
        np.testing.assert_allclose(top, d.probs[d.probs >= 1e-4])
        lines = vertical_lines(ax)
        assert lines["E[C]"] == pytest.approx(d.mean())
        assert lines["CVaR$_{0.3}$[C]"] == pytest.approx(d.cvar(0.3))
    # risk aversion changed the decision: the laws differ
    a, b = (s.distribution for s in sols.values())
    assert not np.array_equal(a.support, b.support)


def test_failure_probabilities_go_to_the_titles_and_units_to_the_axes(shortcut):
    ssp, sols = shortcut
    fail = {name: ssprisk.outcome_probabilities(ssp, sol.policy).at_start["failure"] for name, sol in sols.items()}
    fig = plot_cost_distributions(sols, failure=fail, unit="hours")
    assert len(fig.axes) == len(sols) + 1  # the exceedance panel last
    for ax, (name, p) in zip(fig.axes, fail.items(), strict=False):
        assert ax.get_title() == f"{name}\nP(failure) = {100 * p:.2g}%"  # two digits, however rare
    for ax in fig.axes:
        assert "[hours]" in ax.get_xlabel()
    assert "[probability]" in fig.axes[0].get_ylabel() and "[probability]" in fig.axes[-1].get_ylabel()


def test_every_text_is_at_least_the_minimum_font(shortcut):
    _, sols = shortcut
    fig = plot_cost_distributions(sols, cvar=0.3)
    fig.canvas.draw()
    sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_text()]
    assert sizes and min(sizes) >= MIN_FONT


def test_atoms_below_the_cut_are_not_drawn_but_their_mass_is_stated():
    d = CostDistribution(support=np.array([1.0, 2.0, 3.0]), probs=np.array([0.9, 0.09995, 5e-5]), tail=0.0,
                         max_cost=10.0)  # fmt: skip
    fig = plot_cost_distributions({"p": d}, exceedance=False)
    x, _ = stems(fig.axes[0])
    np.testing.assert_allclose(x, [1.0, 2.0])
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == [f"not drawn: atoms\nbelow 1e-04,\ntogether {5e-5:.2g}"]


def test_the_exceedance_curve_is_the_mass_above_each_cost(shortcut):
    _, sols = shortcut
    ax = plot_exceedance(sols)
    steps = [ln for ln in ax.get_lines() if ln.get_label() in sols]
    assert [ln.get_label() for ln in steps] == list(sols)
    for ln, sol in zip(steps, sols.values(), strict=True):
        d = sol.distribution
        x, y = ln.get_xdata(), ln.get_ydata()
        assert y[0] == pytest.approx(1.0, abs=1e-12) and x[0] == 0.0
        assert y.min() >= 1e-4  # cut at the axis' floor
        for c, p in zip(x[1:], y[1:], strict=True):
            assert p == pytest.approx(d.probs[d.support > c].sum() + d.tail, abs=1e-15)


def test_the_exceedance_curve_counts_the_tail_once_and_no_failure():
    # atoms 1, 2 (0.5, 0.2), a tail of 0.2 beyond max_cost and a failure mass of 0.1 with no cost
    d = CostDistribution(support=np.array([1.0, 2.0]), probs=np.array([0.5, 0.2]), tail=0.2, max_cost=10.0,
                         failure=0.1)  # fmt: skip
    ax = plot_exceedance({"p": d}, min_prob=1e-6)
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == "p"]
    x, y = line.get_xdata(), line.get_ydata()
    np.testing.assert_allclose(x[:3], [0.0, 1.0, 2.0])
    np.testing.assert_allclose(y, [0.9, 0.4, 0.2, 0.2])  # P(C > c): 0.7 + 0.2 before, 0.2 + 0.2 after 1, 0.2 after 2


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="non-empty"):
        plot_cost_distributions({})
    with pytest.raises(TypeError, match="CostDistribution"):
        plot_cost_distributions({"x": [1, 2]})
    d = CostDistribution(support=np.array([1.0]), probs=np.array([1.0]), tail=0.0, max_cost=1.0)
    with pytest.raises(ValueError, match="tail mass"):
        plot_cost_distributions({"x": d}, cvar=1.5)
    assert as_distribution(d) is d
