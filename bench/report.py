"""Benchmark records, the median of repeated timings, the printed table and bench.json.

A ``Measurement`` is one figure: its value (the median over repetitions, or what a ladder of trials
found), the individual samples, its unit, the target it is held against (``at_least`` or
``at_most``), and the raw counts of each trial (steps the core ran, wall seconds, ...) from which the
value can be checked. ``ratio`` is value / target where both are finite and the target is not 0;
``met`` compares value and target in the figure's direction.
"""

from __future__ import annotations

import json
import math
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tiltsitl.base.jsonsafe import jsonable

AT_LEAST, AT_MOST = "at_least", "at_most"


@dataclass
class Measurement:
    key: str                     # stable identifier in bench.json
    label: str                   # what the table prints
    value: float | None          # the median; None when skipped
    unit: str
    samples: list[float] = field(default_factory=list)
    target: float | None = None
    direction: str = AT_LEAST
    note: str = ""
    trials: list[dict] = field(default_factory=list)   # raw counts per repetition (steps, wall s, ...)

    @property
    def ratio(self) -> float | None:
        if self.value is None or not self.target or not math.isfinite(self.value):
            return None
        return self.value / self.target

    @property
    def best(self) -> float | None:
        """The best repetition (highest for at-least figures, lowest for at-most): what the code can do
        when nothing else shares the cores."""
        finite = [x for x in self.samples if math.isfinite(x)]
        if not finite or self.value is None:
            return None
        return max(finite) if self.direction == AT_LEAST else min(finite)

    @property
    def met(self) -> bool | None:
        """Against the target directly (an infinite latency, a target of 0 lost packets have no ratio)."""
        if self.value is None or self.target is None or math.isnan(self.value):
            return None
        return self.value >= self.target if self.direction == AT_LEAST else self.value <= self.target

    def as_dict(self) -> dict:
        return {**asdict(self), "best": self.best, "ratio": self.ratio, "met": self.met}


def skipped(key: str, label: str, unit: str, reason: str, target: float | None = None,
            direction: str = AT_LEAST) -> Measurement:
    return Measurement(key, label, None, unit, target=target, direction=direction, note=f"skipped: {reason}")


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    if v == 0 or 1e-3 <= abs(v) < 1e7:
        return f"{v:,.4g}" if abs(v) < 1000 else f"{v:,.0f}"
    return f"{v:.3e}"


def table(measurements: list[Measurement]) -> str:
    head = ["figure", "median", "best", "unit", "target", "ratio", "met"]
    rows = []
    for m in measurements:
        tgt = "-" if m.target is None else ("≥ " if m.direction == AT_LEAST else "≤ ") + _fmt(m.target)
        met = {True: "yes", False: "NO", None: "-"}[m.met]
        ratio = "-" if m.ratio is None else f"{m.ratio:.2f}"
        value = _fmt(m.value) if m.value is not None else m.note or "-"
        rows.append([m.label, value, _fmt(m.best), m.unit, tgt, ratio, met])
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    line = lambda r: "  ".join(c.ljust(w) if i in (0, 3) else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([line(head), line(["-" * w for w in widths])] + [line(r) for r in rows])


def machine() -> dict:
    import numba
    import numpy

    return {"python": platform.python_version(), "platform": platform.platform(), "cpus": os.cpu_count(),
            "numba": numba.__version__, "numpy": numpy.__version__,
            "numba_threads": numba.config.NUMBA_NUM_THREADS,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def load_average() -> float:
    """The 1-minute load average: other work on this machine's two cores skews every figure."""
    return os.getloadavg()[0]


def write_json(path: Path, measurements: list[Measurement], quick: bool, loads: dict[str, float]) -> None:
    doc = {"quick": quick, "machine": {**machine(), "load_average_1min": loads},
           "measurements": {m.key: m.as_dict() for m in measurements}}
    path.write_text(json.dumps(jsonable(doc), indent=2, allow_nan=False) + "\n")


def median_of(figure, reps: int) -> tuple[float, list[float]]:
    """(median, samples) of ``reps`` calls of ``figure``, each returning the value it measured itself
    (a rate from counted steps and a wall time taken around the work, never the call's own duration)."""
    samples = [float(figure()) for _ in range(reps)]
    return statistics.median(samples), samples
