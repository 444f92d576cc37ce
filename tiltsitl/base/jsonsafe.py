"""Strict JSON out of results: numpy scalars become numbers, paths strings, NaN and infinities null."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np


def jsonable(value):
    """``value`` with every nested dict, list and tuple made strict-JSON serialisable."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Path):
        return str(value)
    return value
