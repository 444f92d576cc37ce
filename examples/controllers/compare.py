"""Fly the paper's cases with four controllers and print a table per case: the paper's ESO-PD and its PID
baseline (built in), and the two example laws of this folder (geometric SE(3), LQR with integral action).

    python examples/controllers/compare.py [case_a case_c ...]

(``python -m gcs.demo`` puts the same tables in its report.)
"""

from __future__ import annotations

import sys
from pathlib import Path

from gcs import compare

HERE = Path(__file__).resolve().parent

if __name__ == "__main__":
    cases = sys.argv[1:] or list(compare.SCENARIOS)
    print(compare.markdown(compare.compare(cases, [str(HERE / "se3.py"), str(HERE / "lqr.py")])))
