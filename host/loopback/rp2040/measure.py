"""Figures from an Rp2040Engine's recorded events (``record=True``): step periods, request to
reply gaps, DE release after the last stop bit. Events are [t_us, board, kind, value] (kinds
in pico.mjs: "S" step, "D" DE level, "T"/"E" a node byte's start bit / stop bit end, "H"/"h"
a host byte's start / end)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["step_times", "cruise_period_errors", "request_reply_gaps", "de_release",
           "pct"]


def pct(values: Iterable[float], q: float) -> float:
    v = list(values)
    return float(np.percentile(v, q)) if v else float("nan")


def step_times(events: list[list], board: int) -> list[tuple[float, int]]:
    """(t_us, rotor position) of every STEP rising edge of one board."""
    return [(e[0], e[3]) for e in events if e[1] == board and e[2] == "S"]


def cruise_period_errors(events: list[list], board: int, nominal_us: float,
                         t0: float = -1e18, t1: float = 1e18) -> list[float]:
    """Period minus nominal for the steps at cruise speed: within each run of steps in one
    direction, from the first to the last window of 8 periods whose mean is within 3% of
    ``nominal_us`` (the ramps at both ends left out; a late step inside the run counts; a
    polled stepper's periods jitter by its poll time around the nominal)."""
    st = [(t, p) for t, p in step_times(events, board) if t0 <= t <= t1]
    out: list[float] = []
    run: list[float] = []

    def flush() -> None:
        w = 8
        ok = [i for i in range(len(run) - w + 1)
              if abs(sum(run[i:i + w]) / w - nominal_us) <= 0.03 * nominal_us]
        if ok:
            out.extend(d - nominal_us for d in run[ok[0]:ok[-1] + w])

    for k in range(1, len(st)):
        d = st[k][1] - st[k - 1][1]
        if k >= 2 and d != st[k - 1][1] - st[k - 2][1]:
            flush()
            run = []
        run.append(st[k][0] - st[k - 1][0])
    flush()
    return out


def _host_frame_ends(events: list[list]) -> list[float]:
    return [e[0] for e in events if e[1] == -1 and e[2] == "h" and e[3] == 0]


def request_reply_gaps(events: list[list]) -> list[float]:
    """For each host frame, last stop bit's end to the first start bit of the next node byte
    (before the host's next frame): µs."""
    ends = _host_frame_ends(events)
    starts = sorted(e[0] for e in events if e[2] == "T")
    out = []
    j = 0
    for k, te in enumerate(ends):
        nxt = ends[k + 1] if k + 1 < len(ends) else float("inf")
        while j < len(starts) and starts[j] < te:
            j += 1
        if j < len(starts) and starts[j] < nxt:
            out.append(starts[j] - te)
    return out


def de_release(events: list[list], board: int) -> list[float]:
    """For each DE fall of one board: µs after the stop bit of the last byte it sent."""
    last_e = None
    out = []
    for e in events:
        if e[1] != board:
            continue
        if e[2] == "E":
            last_e = e[0]
        elif e[2] == "D" and e[3] == 0 and last_e is not None:
            out.append(e[0] - last_e)
            last_e = None
    return out


def step_runs(events: list[list], board: int) -> list[list[float]]:
    """Step periods (µs) grouped in runs of one direction (a reversal starts a new run; the
    period across a reversal belongs to neither)."""
    st = step_times(events, board)
    runs: list[list[float]] = []
    cur: list[float] = []
    for k in range(1, len(st)):
        d = st[k][1] - st[k - 1][1]
        if k >= 2 and d != st[k - 1][1] - st[k - 2][1]:
            if cur:
                runs.append(cur)
            cur = []
            continue
        cur.append(st[k][0] - st[k - 1][0])
    if cur:
        runs.append(cur)
    return runs


def stalls(events: list[list], board: int, slowest_us: float) -> list[float]:
    """Periods inside a run of one direction longer than ``slowest_us`` (the profile's slowest
    period, 1/start_speed): how long each such step was held (µs, period - slowest_us)."""
    return [d - slowest_us for run in step_runs(events, board) for d in run[1:]
            if d > slowest_us]


def local_period_errors(events: list[list], board: int, half: int = 4) -> list[float]:
    """|period - median of its 2*half neighbours in the same run| (µs): the jitter of a step
    against the smooth speed profile around it (ramps change the period slowly)."""
    out: list[float] = []
    for run in step_runs(events, board):
        for i in range(half, len(run) - half):
            nb = run[i - half:i] + run[i + 1:i + 1 + half]
            out.append(abs(run[i] - float(np.median(nb))))
    return out
