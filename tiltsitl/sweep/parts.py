"""A sweep's output folder while it runs: the plan, one CSV part per finished chunk, and the merge.

    DIR/sweep.json                 what was asked (mission, runs, --vary, --samples, --seed, chunk size):
                                   ``--resume DIR`` rebuilds the same vehicles and chunks from it
    DIR/parts/chunk-000042.csv     the rows of chunk 42, written when it arrives (to a temporary name,
                                   then renamed: a part is whole or absent, never half written)
    DIR/results.csv                every part merged in vehicle order, once all chunks are in

A row's floats go through ``repr`` and back, which is exact: the merged table is the same bytes
whichever worker flew which chunk, in whichever order they arrived.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

PLAN_NAME, PARTS_DIR = "sweep.json", "parts"
INT_COLUMNS, STR_COLUMNS = ("vehicle", "stable"), ("run", "outcome")


class PartsError(ValueError):
    """An output folder that cannot be resumed; the message says why."""


def part_path(out: Path, chunk_id: int) -> Path:
    return out / PARTS_DIR / f"chunk-{chunk_id:06d}.csv"


def cell(v) -> str:
    """A table cell: floats exactly (repr), NaN empty."""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def parse_cell(column: str, text: str):
    if column in STR_COLUMNS:
        return text
    if column in INT_COLUMNS:
        return int(text)
    return math.nan if text == "" else float(text)


def write_rows(path: Path, columns: list[str], rows: list[dict]) -> None:
    """``rows`` as CSV with ``columns`` (a missing value is empty), written whole or not at all."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow([cell(r.get(c, math.nan)) for c in columns])
    os.replace(tmp, path)


def read_rows(path: Path) -> tuple[list[str], list[dict]]:
    with path.open(newline="") as f:
        reader = csv.reader(f)
        columns = next(reader)
        return columns, [{c: parse_cell(c, t) for c, t in zip(columns, line)} for line in reader]


def write_part(out: Path, chunk_id: int, rows: list[dict]) -> None:
    columns = list(dict.fromkeys(c for r in rows for c in r))
    write_rows(part_path(out, chunk_id), columns, rows)


def finished_chunks(out: Path) -> set[int]:
    """The ids of the chunks whose parts are in the folder."""
    folder = out / PARTS_DIR
    if not folder.is_dir():
        return set()
    return {int(p.stem.split("-")[1]) for p in folder.glob("chunk-*.csv")}


def read_parts(out: Path, chunk_ids: list[int]) -> list[dict]:
    """Every row of the given chunks' parts, in vehicle order."""
    rows = []
    for cid in chunk_ids:
        rows += read_rows(part_path(out, cid))[1]
    return sorted(rows, key=lambda r: r["vehicle"])


def clear(out: Path) -> None:
    """Remove the parts of an earlier sweep into ``out`` (a new sweep there starts afresh)."""
    for path in (out / PARTS_DIR).glob("chunk-*.csv") if (out / PARTS_DIR).is_dir() else ():
        path.unlink()


def write_plan(out: Path, plan: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / PLAN_NAME).write_text(json.dumps(plan, indent=2) + "\n")


def read_plan(out: Path) -> dict:
    path = out / PLAN_NAME
    if not path.is_file():
        raise PartsError(f"--resume {out}: no {PLAN_NAME} there (not the folder of a sweep started with --out)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise PartsError(f"--resume {out}: {PLAN_NAME} is not valid JSON ({e})") from None
