"""A runtime change of a parameter that selects another variant of the compiled core (SIM_SENS_PRESET, CTL_ALLOC:
``core.kernel_variant``) without stopping the clock.

A variant that this process has not run yet is compiled by numba on the first call that needs it: about 15 s on
an idle machine, 90 s on a loaded one, during which the serving loop (one thread) would stand still. So the
parameter store (``protocol.params.ParamStore``) asks ``Kernels`` first. A variant this process runs already,
or one numba's on-disk cache holds for every entry point (``core.WARM_ENTRIES``: loading it takes a fraction
of a second), is switched to at once. Any other is compiled in a background process (``core.compile_in_background``,
at a low priority) while the vehicles fly on the kernel they have; the store holds the new value back from the
core's row (a read of the parameter gives it, so PARAM_VALUE echoes what was set) and writes it at the first
logic pass after the cache holds the variant: between two calls of the core, at a control period, and says so.

``Kernels`` also starts the compile of the VARIANTS not cached yet when a server starts (``warm_others``), and
knows which compile covers which variant, so that one variant is never compiled twice at once.
"""

from __future__ import annotations

import subprocess
import time
from dataclasses import dataclass, field

import numpy as np

from tiltsitl import core
from tiltsitl.base import airframe

KERNEL_PARAMS = frozenset({"SIM_SENS_PRESET", "CTL_ALLOC"})   # the parameters ``core.kernel_variant`` reads
CHECK_PERIOD_S = 0.5      # wall seconds between two looks at numba's cache index while a variant is awaited
AHEAD_NICE = 10           # a compile ahead of need (a server's start) takes only an idle core's time ...
ASKED_NICE = 0            # ... one a vehicle waits for takes its share (a loaded machine starves a niced one)


def describe(variant: tuple[bool, bool]) -> str:
    """A variant in words: 'the core with sensors and the constrained allocation'."""
    sensing, constraining = variant
    parts = [p for p, on in (("sensors", sensing), ("the constrained allocation", constraining)) if on]
    return "the core with " + " and ".join(parts) if parts else "the core without sensors or constraints"


@dataclass
class Compile:
    """A background compile of ``variant`` at the priority ``nice``."""
    proc: subprocess.Popen
    variant: tuple[bool, bool]
    nice: int
    started_s: float = field(default_factory=time.monotonic)


class Kernels:
    """The variants of the compiled core a fleet of parameter rows ``rows`` (N, ROW.size; the stores write
    into them) runs or awaits. ``start_compile(list of variant parameter dicts, nice) -> Popen`` starts a
    background compile (``core.compile_in_background``; a test may pass one that fails)."""

    def __init__(self, rows: np.ndarray, start_compile=core.compile_in_background):
        self._rows = rows
        self._start_compile = start_compile
        self.loaded = {core.kernel_variant(rows)}   # this process compiles or loads it before its first step
        self.compiles: list[Compile] = []
        self._checked_s = -np.inf
        self._cached: set[tuple[bool, bool]] = set()

    def warm_others(self) -> None:
        """Compile the VARIANTS the cache does not hold yet, in the background, a process each (a server's start)."""
        af = airframe.load()
        for name in core.uncached_variants():
            variant = core.kernel_variant(core.parameter_row(af, core.VARIANTS[name])[np.newaxis])
            self.compiles.append(Compile(self._start_compile([core.VARIANTS[name]], AHEAD_NICE), variant, AHEAD_NICE))

    def needed(self, row: np.ndarray, candidate: np.ndarray) -> tuple[bool, bool]:
        """The variant the whole fleet needs once ``row`` (one of ``rows``) is ``candidate``."""
        rows = self._rows.copy()
        for i in range(rows.shape[0]):
            if np.shares_memory(self._rows[i], row):
                rows[i] = candidate
                return core.kernel_variant(rows)
        raise ValueError("the row is not one of the fleet's")

    def ready(self, variant: tuple[bool, bool], force_check: bool = False) -> bool:
        """Whether switching to ``variant`` now costs no compile: this process runs it, or the cache holds it
        (looked at once every CHECK_PERIOD_S of the wall clock, or now with ``force_check``)."""
        if variant in self.loaded:
            return True
        now = time.monotonic()
        if force_check or now - self._checked_s >= CHECK_PERIOD_S:
            self._checked_s = now
            self._cached = core.cached_variants(core.WARM_ENTRIES) or set()
        return variant in self._cached

    def prepare(self, variant: tuple[bool, bool]) -> Compile:
        """The background compile of ``variant`` a vehicle now waits for: one under way at ASKED_NICE, or a new
        one (a compile of it ahead of need, at AHEAD_NICE, gives way)."""
        for job in self.compiles:
            if job.variant == variant and job.proc.poll() is None:
                if job.nice <= ASKED_NICE:
                    return job
                job.proc.terminate()
        job = Compile(self._start_compile([core.variant_params(variant)], ASKED_NICE), variant, ASKED_NICE)
        self.compiles.append(job)
        return job

    def failed(self, variant: tuple[bool, bool]) -> int | None:
        """The exit code of the latest compile of ``variant`` once it ended without the variant in the cache
        (None: under way, or done)."""
        jobs = [j for j in self.compiles if j.variant == variant]
        code = jobs[-1].proc.poll() if jobs else None
        if code is None or self.ready(variant, force_check=True):
            return None
        return code

    def switched(self, variant: tuple[bool, bool]) -> None:
        """The fleet's rows now select ``variant``: this process runs it from the next call on."""
        self.loaded.add(variant)
