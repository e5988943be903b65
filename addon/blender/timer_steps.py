"""Step generators run from a modal operator's timer: work on Blender data (sampling the armatures,
preparing a job, reading Grease Pencil frames) is a generator that yields between parts of it, so
that the interface redraws in between; each timer tick advances it for a budget of time. Without an
event loop (blender --background, an operator called from a script) the same generator is drained.
"""
import time

STEP_BUDGET_S = 0.03  # of a timer tick: the interface redraws between ticks


def drain(steps):
    """Run a step generator to its end; its return value."""
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value


def step(steps, budget_s=STEP_BUDGET_S):
    """Advance a step generator by at least one step and for about budget_s; True when it has ended."""
    return _advance(steps, budget_s)[0]


def step_result(steps, budget_s=STEP_BUDGET_S):
    """As step(), for a generator with a result: its return value once it has ended, else None."""
    ended, value = _advance(steps, budget_s)
    return value if ended else None


def _advance(steps, budget_s):
    """(ended, return value): steps go on while the next one, were it as long as the last, would end
    within budget_s (a step as long as a redraw then runs alone in its tick)."""
    t_end = time.monotonic() + budget_s
    while True:
        t0 = time.monotonic()
        try:
            next(steps)
        except StopIteration as stop:
            return True, stop.value
        now = time.monotonic()
        if now + (now - t0) > t_end:
            return False, None
