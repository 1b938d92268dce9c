"""Late commands (coord_nn_control.late_commands): what the plant applies at each tick when
the answers arrive late, as the real-time simulator applies the newest answer it has."""
import numpy as np
import pytest

from coord_nn_control.late_commands import CommandLag, LateCommands


def applied(lag: CommandLag, ticks: int = 8) -> list[float]:
    late = LateCommands(lag, np.array([-1.0]))
    return [float(late(np.array([float(k)]))[0]) for k in range(ticks)]


@pytest.mark.parametrize("delay, expected", [
    (0, [0, 1, 2, 3, 4, 5, 6, 7]),
    (1, [-1, 0, 1, 2, 3, 4, 5, 6]),
    (2, [-1, -1, 0, 1, 2, 3, 4, 5]),
])
def test_every_answer_d_ticks_late(delay, expected):
    assert applied(CommandLag(delay)) == expected


def test_a_late_answer_leaves_the_previous_one_for_its_tick():
    late = LateCommands(CommandLag(0, 0.5, seed=3), np.array([-1.0]))
    out = [float(late(np.array([float(k)]))[0]) for k in range(2000)]
    held = sum(a != k for k, a in enumerate(out))
    # each tick applies its own answer or, when that one is late, the one before it
    assert all(a in (k, k - 1) for k, a in enumerate(out))
    assert held == late.late_ticks and 900 < held < 1100


def test_bad_lags_are_refused():
    for bad in (dict(delay=-1), dict(late_fraction=1.5)):
        with pytest.raises(ValueError):
            CommandLag(**bad)


def test_a_stall_holds_one_command_and_its_answers_arrive_together():
    late = LateCommands(CommandLag(0, 0.05, seed=1, stall=4), np.array([-1.0]))
    out = [float(late(np.array([float(k)]))[0]) for k in range(400)]
    held = [k for k, a in enumerate(out) if a != k]
    starts = [k for k in held if k - 1 not in held]
    assert starts and all(out[k:k + 4] == [k - 1] * 4 for k in starts)
    assert all(out[k + 4] == k + 4 for k in starts if k + 4 < len(out))
