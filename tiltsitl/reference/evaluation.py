"""What a run is judged on: the evaluation window and how settling is measured.

Shared by mission files (``[evaluation]``), the metrics (``tiltsitl.analysis.metrics``) and sweeps.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Evaluation:
    window_s: tuple[float, float | None] = (0.0, None)  # [start, end] of the error statistics; None: to the end
    settle_on: str = "auto"          # "position", "attitude", "none", or "auto" (whichever reference steps)
    settle_band: float = 0.02        # settled when the error stays within this fraction of the step size
    step_time_s: float = 0.0         # when the step of the reference starts (settling time counts from here)
