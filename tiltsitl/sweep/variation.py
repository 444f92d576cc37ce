"""What varies in a sweep or across a fleet: ``--vary NAME=START:STOP[:COUNT]`` parsed and checked against the
parameter registry, and the points it gives, a grid or a seeded Monte-Carlo sample.

Pure (numpy and the registry): the ground station's fleet flights (gcs/fleet.py) parse their ``--vary`` with it
too, without loading the compiled core that ``sweep/batch.py`` flies.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from tiltsitl.base.params import ParamError, lookup


class SweepError(ValueError):
    """A sweep that cannot be run as asked; the message names the parameter or option."""


# --- what varies --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Variation:
    """One parameter's range, in the registry's user units; ``count`` None for Monte-Carlo."""

    name: str
    start: float
    stop: float
    count: int | None
    integer: bool = False

    def grid_values(self) -> np.ndarray:
        values = np.linspace(self.start, self.stop, self.count)
        if self.integer:
            if np.any(values != np.round(values)):
                raise SweepError(f"{self.name} takes whole numbers; {self.start:g}:{self.stop:g}:{self.count} "
                                 f"gives {', '.join(f'{v:g}' for v in values)}")
        return values

    def as_dict(self) -> dict:
        return {"name": self.name, "start": self.start, "stop": self.stop, "count": self.count,
                "unit": lookup(self.name).unit}


def parse_variation(spec: str, monte_carlo: bool = False) -> Variation:
    """``NAME=START:STOP:COUNT`` (COUNT optional with Monte-Carlo) -> Variation, checked against the
    registry: the name exists and is simulated by the core, both ends are in its range."""
    name, sep, rng = spec.partition("=")
    name = name.strip()
    if not sep or not name:
        raise SweepError(f"--vary {spec!r}: expected NAME=START:STOP:COUNT")
    try:
        prm = lookup(name)
    except ParamError as e:
        raise SweepError(f"--vary {spec!r}: {e}") from None
    if not prm.in_row:
        raise SweepError(f"--vary {prm.name}: not a parameter of the simulation core "
                         f"(it only configures the SITL server), so it cannot vary in a sweep")
    parts = rng.split(":")
    if len(parts) not in ((2, 3) if monte_carlo else (3,)):
        form = "START:STOP[:COUNT]" if monte_carlo else "START:STOP:COUNT"
        raise SweepError(f"--vary {prm.name}: expected {prm.name}={form}, got {rng!r}")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise SweepError(f"--vary {prm.name}: START and STOP must be numbers, got {rng!r}") from None
    for value in (start, stop):
        try:
            prm.check(value)
        except ParamError as e:
            raise SweepError(f"--vary {e}") from None
    count = None
    if len(parts) == 3:
        try:
            count = int(parts[2])
        except ValueError:
            raise SweepError(f"--vary {prm.name}: COUNT must be a whole number, got {parts[2]!r}") from None
        if count < 1:
            raise SweepError(f"--vary {prm.name}: COUNT must be at least 1, got {count}")
        if count == 1 and start != stop:
            raise SweepError(f"--vary {prm.name}: COUNT 1 needs START == STOP, got {start:g}:{stop:g}")
    var = Variation(prm.name, start, stop, None if monte_carlo else count, prm.integer)
    if not monte_carlo:
        var.grid_values()  # whole-number check now, with the parameter's name
    return var


def check_distinct(variations: list[Variation]) -> None:
    seen = set()
    for v in variations:
        if v.name in seen:
            raise SweepError(f"--vary {v.name} given twice")
        seen.add(v.name)


def grid(variations: list[Variation]) -> list[dict[str, float]]:
    """Cartesian product of the ranges, the last varying fastest."""
    axes = [v.grid_values() for v in variations]
    return [{v.name: float(x) for v, x in zip(variations, point)} for point in itertools.product(*axes)]


def monte_carlo(variations: list[Variation], samples: int, seed: int, start: int = 0) -> list[dict[str, float]]:
    """Points ``start`` .. ``samples`` - 1, each parameter uniform in [min, max] of its range (integers:
    each whole number equally likely). Point i's values come from counter block i of a Philox
    generator keyed with ``seed`` (one block, four 64-bit words, per four parameters): they depend on
    the seed and i alone, never on how many points there are or how they are chunked."""
    blocks = max(1, math.ceil(len(variations) / 4))
    gen = np.random.Philox(key=seed)
    gen.advance(start * blocks)
    n = max(samples - start, 0)
    words = gen.random_raw(size=n * blocks * 4).reshape(n, blocks * 4)
    u = (words >> np.uint64(11)).astype(float) * 2.0**-53  # 53 random bits: uniform in [0, 1)
    columns = {}
    for j, v in enumerate(variations):
        lo, hi = min(v.start, v.stop), max(v.start, v.stop)
        if v.integer:
            first, last = math.ceil(lo), math.floor(hi)
            columns[v.name] = np.minimum(first + np.floor(u[:, j] * (last - first + 1)), last)
        else:
            columns[v.name] = lo + (hi - lo) * u[:, j]
    return [{name: float(col[i]) for name, col in columns.items()} for i in range(n)]
