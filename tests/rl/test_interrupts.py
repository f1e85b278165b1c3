"""rl.interrupts in-process, with real signals: a section is never cut, an interrupt fires once."""

import signal

import pytest

from rl import interrupts
from rl.interrupts import Interrupted


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_inside_a_deferred_section_is_raised_at_its_end_and_later_ones_are_ignored(sig):
    before = signal.getsignal(sig)
    done = []
    with interrupts.handled():
        with pytest.raises(Interrupted) as caught:
            with interrupts.deferred():
                signal.raise_signal(sig)
                done.append("the rest of the section")  # runs: the signal waits for the section's end
        assert caught.value.signum == sig and done == ["the rest of the section"]
        signal.raise_signal(signal.SIGINT)  # the command is shutting down: a second Ctrl-C is ignored
        signal.raise_signal(signal.SIGTERM)
    assert signal.getsignal(sig) is before, "the previous handler is back"


def test_outside_a_section_the_signal_raises_at_once_and_a_new_command_is_interruptible_again():
    for _ in range(2):
        with interrupts.handled():
            with pytest.raises(Interrupted):
                signal.raise_signal(signal.SIGINT)
                pytest.fail("not reached")


def test_an_error_inside_a_deferred_section_wins_over_the_signal_that_waited():
    with interrupts.handled():
        with pytest.raises(ValueError):
            with interrupts.deferred():
                signal.raise_signal(signal.SIGTERM)
                raise ValueError("the section's own error")
    with interrupts.deferred():  # later, outside any command: the signal that waited is gone with the error
        pass
