"""Benchmark records, the median of repeated timings, the printed table and bench.json.

A ``Measurement`` is one figure: its median value over repetitions, the individual samples, its
unit, and the target it is held against (``at_least`` or ``at_most``). ``ratio`` is always
value / target, so ``met`` reads off the direction: >= 1 for an at-least target, <= 1 for at-most.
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
from typing import Callable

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

    @property
    def ratio(self) -> float | None:
        if self.value is None or self.target is None or not math.isfinite(self.value):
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
        r = self.ratio
        if r is None:
            return None
        return r >= 1.0 if self.direction == AT_LEAST else r <= 1.0

    def as_dict(self) -> dict:
        return {**asdict(self), "best": self.best, "ratio": self.ratio, "met": self.met}


def skipped(key: str, label: str, unit: str, reason: str, target: float | None = None,
            direction: str = AT_LEAST) -> Measurement:
    return Measurement(key, label, None, unit, target=target, direction=direction, note=f"skipped: {reason}")


def timed_median(fn: Callable[[], float | None], reps: int) -> tuple[float, list[float]]:
    """Run ``fn`` ``reps`` times; each call returns its own figure (or None: use its wall seconds).
    Returns (median, samples)."""
    samples = []
    for _ in range(reps):
        t0 = time.perf_counter()
        v = fn()
        samples.append(time.perf_counter() - t0 if v is None else float(v))
    return statistics.median(samples), samples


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
