"""Whether a real-time run kept its rate, and what the benchmark found this machine can keep."""

from __future__ import annotations

__all__ = ["BENCHMARK_RATES", "LATE_FRACTION_LIMIT", "latency_warning", "realtime_warning"]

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
    (20, "process-per-segment"): (100.0, "with --rt-priority 50 only: BENCHMARKS.md 'Real time at the design "
                                         "rate', quiet machine 2026-12-22: 0.20-0.37 % late; at normal priority "
                                         "1.0-4.6 % late; lower rates not measured"),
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


def latency_warning(*, median_ms, p99_ms, tolerated_ms, rate_hz: float):
    """The warning line of a real-time run whose commands arrived later than its design holds, or None.

    ``tolerated_ms`` is the largest uniform command latency with which the nominal loop of the run's
    K at its period is still stable (``synthesis.latency.design_latency``); a run whose median
    arrival after the tick (``median_ms``) exceeds it ran a loop that is not the one certified (a
    uniform latency that large makes it unstable). None when a figure is missing.

    Parameters
    ----------
    median_ms, p99_ms : float or None
        Command latency (arrival after the tick), median and 99th percentile, ms.
    tolerated_ms : float or None
        Largest uniform command latency the nominal loop holds, ms.
    rate_hz : float
        The gains' control rate, Hz.

    Returns
    -------
    str or None
    """
    if median_ms is None or tolerated_ms is None or not median_ms > tolerated_ms:
        return None
    p99 = "n/a" if p99_ms is None else f"{p99_ms:.2f}"
    return (f"warning: commands arrived later than this design holds: median {median_ms:.2f} ms (p99 {p99} ms) "
            f"after the tick, where the nominal loop at {rate_hz:g} Hz is stable only up to a uniform "
            f"{tolerated_ms:.2f} ms (synthesis.latency); the loop that ran is not the one certified")
