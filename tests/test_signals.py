"""Tests of pansharp_cli.signals: stop signals as exceptions, raised at once or deferred."""

import os
import signal

import pytest

from pansharp_cli import signals


def test_raising_turns_sigterm_into_an_interruption_with_its_exit_code():
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(signals.Interrupted) as e:
        with signals.raising():
            os.kill(os.getpid(), signal.SIGTERM)
    assert isinstance(e.value, KeyboardInterrupt) and e.value.exit_code == 143
    assert signal.getsignal(signal.SIGTERM) is before  # handlers restored on the way out


def test_deferred_records_the_first_signal_and_raises_at_the_check():
    with signals.deferred() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.signum == signal.SIGTERM  # recorded, nothing raised yet
        with pytest.raises(signals.Interrupted) as e:
            stop.check()
    assert e.value.exit_code == 128 + signal.SIGTERM


def test_a_second_signal_stops_at_once():
    with signals.deferred() as stop:
        os.kill(os.getpid(), signal.SIGINT)
        with pytest.raises(signals.Interrupted):
            os.kill(os.getpid(), signal.SIGTERM)
    assert stop.signum == signal.SIGINT


def test_exit_code_of_a_plain_keyboard_interrupt_is_130():
    assert signals.exit_code(KeyboardInterrupt()) == 130
