"""The control rate `cdrpr run` may use, checked before anything starts.

The rate feeds derived parameters the user cannot set on the command line, so each is
checked here with a message that says what to change and which rates would work:

* the pose-rate filter's cut-off (controller/velocity.py, 20 Hz) must stay below the
  Nyquist frequency, rate / 2: the rate must be above 40 Hz;
* the CAN budget must carry the rate (drivers/budget.py, ``can.load_limit``);
* against the emulator, its physics rate (``emulator.physics_rate_hz``) must be a whole
  multiple of the control rate (one SYNC = a whole number of physics steps).
"""

from __future__ import annotations

from collections.abc import Callable

from cdrpr.controller.velocity import DEFAULT_CUTOFF_HZ
from cdrpr.drivers.budget import Budget
from cdrpr.tools.errors import UsageError

#: rates offered on a rig (any rate that passes the checks works; these are the round ones)
RIG_CANDIDATES = (80.0, 100.0, 125.0, 150.0, 160.0, 200.0, 250.0, 400.0, 500.0, 1000.0)
#: the lowest rate offered: the shipped gains, tuned at 200 Hz, were seen to track the default
#: trajectory at 80, 100, 125 and 200 Hz (lockstep, 4 s); at 50 Hz it ends in a safe stop
#: (tension distribution infeasible). A rate in between is allowed, not offered.
LOWEST_OFFERED_HZ = 80.0


def rate_problems(rate: float, budget: Budget, physics_rate_hz: float | None) -> list[str]:
    """What is wrong with ``rate`` (empty: it works). ``physics_rate_hz``: the emulator's
    (None on a rig)."""
    problems = []
    if not rate > 2.0 * DEFAULT_CUTOFF_HZ:
        problems.append(f"the pose-rate filter's {DEFAULT_CUTOFF_HZ:g} Hz cut-off needs a "
                        f"rate above {2.0 * DEFAULT_CUTOFF_HZ:g} Hz (Nyquist)")
    if not budget.ok:
        problems.append(f"the CAN bus cannot carry it: {budget.message()}")
    if physics_rate_hz is not None:
        ratio = physics_rate_hz / rate
        if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio):
            problems.append(f"the emulator's physics rate (emulator.physics_rate_hz = "
                            f"{physics_rate_hz:g} Hz) is not a whole multiple of it")
    return problems


def candidates(physics_rate_hz: float | None) -> list[float]:
    """Round rates to offer: the whole-Hz divisors of the physics rate, or `RIG_CANDIDATES`."""
    if physics_rate_hz is None:
        return list(RIG_CANDIDATES)
    out = []
    n = 1
    while physics_rate_hz / n >= LOWEST_OFFERED_HZ:
        r = physics_rate_hz / n
        if r == round(r):
            out.append(r)
        n += 1
    return sorted(out)


def check_rate(rate: float, budget_at: Callable[[float], Budget],
               physics_rate_hz: float | None) -> None:
    """Refuse ``rate`` (`UsageError`, one line) with the reasons and the rates that work."""
    problems = rate_problems(rate, budget_at(rate), physics_rate_hz)
    if not problems:
        return
    good = [r for r in candidates(physics_rate_hz)
            if not rate_problems(r, budget_at(r), physics_rate_hz)]
    where = "against the emulator" if physics_rate_hz is not None else "on this bus"
    offer = (f"; rates that work {where}: {', '.join(f'{r:g}' for r in good)} Hz" if good
             else "; no round rate works with this configuration")
    raise UsageError(f"--rate {rate:g} Hz: {'; '.join(problems)}{offer}")
