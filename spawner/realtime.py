"""Whether a real-time run kept its rate, and what the benchmark found this machine can keep."""

from __future__ import annotations

__all__ = ["BENCHMARK_RATES", "LATE_FRACTION_LIMIT", "realtime_warning"]

#: A real-time run whose late periods exceed this share of its steps is not real time.
LATE_FRACTION_LIMIT = 0.01
#: Achieved steps/s below this fraction of the design rate is not real time (the rest is the
#: resolution of the wall-clock measurement over a short run).
RATE_FRACTION = 0.99
#: (N, layout) -> (highest rate in Hz with < 1 % late periods over 60 s, where it was measured):
#: BENCHMARKS.md (2-core machine, process per segment, bag on).
BENCHMARK_RATES = {
    (10, "process-per-segment"): (100.0, "BENCHMARKS.md 'Real time at the design rate', quiet machine "
                                         "2026-12-22: 100 Hz, at most 0.03 % late in 3 x 60 s"),
    (40, "process-per-segment"): (10.0, "BENCHMARKS.md 'Node graph' (20 Hz: 2.75 % late)"),
}


def realtime_warning(*, n: int, layout: str, rate_hz: float, steps: int, steps_per_s, late_periods: int):
    """The warning line of a real-time run that was not real time, or None.

    Parameters
    ----------
    n : int
    layout : str
    rate_hz : float
        The design rate of the gains (``control_rate_hz``): the rate the simulator is paced at.
    steps : int
    steps_per_s : float or None
        Achieved steps per wall second.
    late_periods : int

    Returns
    -------
    str or None
    """
    if not steps:
        return None
    late = late_periods / steps
    slow = steps_per_s is not None and steps_per_s < RATE_FRACTION * rate_hz
    if not slow and late <= LATE_FRACTION_LIMIT:
        return None
    bench = BENCHMARK_RATES.get((n, layout))
    where = (f"the benchmark's highest rate for N={n} {layout} is {bench[0]:g} Hz ({bench[1]})" if bench
             else f"the benchmark has no real-time rate for N={n} {layout} (BENCHMARKS.md)")
    achieved = "n/a" if steps_per_s is None else f"{steps_per_s:.1f}"
    return (f"warning: not real time: {achieved} steps/s against the design rate {rate_hz:g} Hz, late periods "
            f"{late_periods} of {steps} ({100 * late:.1f} %, limit {100 * LATE_FRACTION_LIMIT:g} %); {where}; "
            "the rate is the gains' control_rate_hz (python -m synthesis --rate R designs gains for another)")
