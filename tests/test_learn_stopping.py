"""Tests of pansharp_cli.learn.stopping: the plateau rule (the held-out loss in an adaptation:
tests/test_learn_adapt.py)."""

from pansharp_cli.learn import stopping


def test_a_plateau_is_patience_losses_none_one_percent_under_the_best():
    assert not stopping.plateaued([1.0, 0.9, 0.8], 2)
    assert not stopping.plateaued([1.0, 0.9, 0.895], 2)
    assert stopping.plateaued([1.0, 0.9, 0.895, 0.95], 2)
    assert stopping.plateaued([1.0, 0.995], 1) and not stopping.plateaued([], 1)
