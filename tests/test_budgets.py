"""Named budgets are training steps, so that a budget gives the same model on any machine; the per-link budget is
shared among networks by area, then by need."""

import numpy as np
import pytest

from redsdf.fitting.fit import articulated_budget, budget
from redsdf.fitting.links import _budget, link_budget, share_by_area, share_by_need

NAMES = ("tiny", "minute", "default", "hour")


@pytest.mark.parametrize("name", NAMES)
def test_named_budgets_count_steps_not_minutes(name):
    for config in (budget(name), articulated_budget(name)):
        assert config.train_minutes is None and config.train.max_minutes is None
        assert config.train.epochs * config.train.steps_per_epoch > 0
    links = link_budget(name)
    assert links.train_minutes is None
    assert _budget(links)[1] == "steps"


def test_the_demo_budget_is_the_documented_step_count():
    config = budget("minute").train
    assert config.epochs * config.steps_per_epoch == 3_700


def test_wall_clock_stays_one_option_away():
    from dataclasses import replace

    assert _budget(replace(link_budget("default"), train_minutes=5.0)) == (5.0, "minutes")


def test_share_by_area_goes_with_the_square_root_of_area_and_sums_to_the_total():
    shares = share_by_area([1.0, 4.0, 0.25], 3500.0)
    assert np.isclose(sum(shares), 3500.0)
    assert np.allclose(shares, [1000.0, 2000.0, 500.0])


def test_share_by_need_drops_shares_below_the_least_and_reshares_them():
    # need = score x area: 0.001, 0.004, 0.00001 -> the last one's share would be 2 steps of 1000, under 50
    shares = share_by_need([0.001, 0.002, 0.001], [1.0, 2.0, 0.01], 1000.0, least=50.0)
    assert shares[2] == 0.0
    assert np.allclose(shares[:2], [200.0, 800.0])
    assert share_by_need([float("nan"), 0.0], [1.0, 1.0], 100.0, least=1.0) == [0.0, 0.0]
