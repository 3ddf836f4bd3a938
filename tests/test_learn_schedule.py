"""Tests of pansharp_cli.learn.schedule and of the schedule option of an adaptation."""

import pytest

from pansharp_cli.errors import UsageError
from pansharp_cli.learn.adapt import AdaptOptions
from pansharp_cli.learn.schedule import FLOOR, learning_rate


def test_constant_is_the_rate_and_cosine_warms_up_then_decays_to_its_floor():
    assert [learning_rate(1e-3, "constant", s, 100) for s in (0, 50, 99)] == [1e-3] * 3
    rates = [learning_rate(1e-3, "cosine", s, 100) for s in range(100)]
    assert rates[0] == pytest.approx(1e-4) and max(rates) == pytest.approx(1e-3)
    peak = rates.index(max(rates))
    assert peak == 5 and all(a < b for a, b in zip(rates[:peak], rates[1:peak + 1]))  # warm-up: 5 % of the steps
    assert all(a >= b for a, b in zip(rates[peak:], rates[peak + 1:]))
    assert rates[-1] == pytest.approx(1e-3 * FLOOR)
    with pytest.raises(ValueError):
        learning_rate(1e-3, "step", 0, 10)


def test_an_adaptation_refuses_an_unknown_schedule_and_a_decay_without_a_number_of_steps():
    with pytest.raises(UsageError, match="schedule 'linear'"):
        AdaptOptions(schedule="linear")
    with pytest.raises(UsageError, match="needs a number of steps"):
        AdaptOptions(schedule="cosine", minutes=1.0)
    assert AdaptOptions(schedule="cosine", steps=10).schedule == "cosine"
