"""The stall of a runtime switch to another variant of the compiled core, measured from outside:
``python -m bench.kernel_switch [--tree DIR ...] [--seconds S]``.

For each source tree (default: this one), a ``tiltsitl serve`` whose numba cache is EMPTY (NUMBA_CACHE_DIR
a fresh folder, so every variant is cold), a pymavlink client that waits for the loop to run (the first
ATTITUDE), sets SIM_SENS_PRESET 1 (the kernel with sensors, never compiled there) and then records, for S
wall seconds, the ATTITUDE stream's time_boot_ms against its own wall clock. The stall is the longest wall
interval in which the vehicle's clock did not move on; "switched" is the wall time from the PARAM_SET to the
text that says the new kernel is in effect (the tree's own wording), or to the first telemetry after the
stall for a tree that compiles in its loop.

The helpers ``copy_cache`` and ``forget_variant`` give a test a cache in which one variant is cold while the
others load (cheaper than an empty one: only the entry points compile).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.harness import Gcs
from tiltsitl.base.params import BY_NAME
from tiltsitl.launch import Sitl, free_udp_port
from tiltsitl.mavlink.wire import param_field, param_type_of

ROOT = Path(__file__).resolve().parents[1]
SWITCH_START_TIMEOUT_S = 600.0   # a cold cache compiles the default kernel first (minutes on a loaded machine)


def copy_cache(dest: Path) -> None:
    """Copy this tree's numba cache (every ``__pycache__`` of the package) into ``dest``, laid out as numba
    reads it when NUMBA_CACHE_DIR is ``dest`` (its own rule for the sub-folder of a source folder)."""
    from numba.core.caching import _CacheLocator   # the rule numba applies to NUMBA_CACHE_DIR

    for pycache in (ROOT / "tiltsitl").rglob("__pycache__"):
        sub = dest / _CacheLocator.get_suitable_cache_subpath(str(pycache.parent / "any.py"))
        files = [f for f in pycache.iterdir() if f.suffix in (".nbi", ".nbc")]
        if files:
            sub.mkdir(parents=True, exist_ok=True)
            for f in files:
                shutil.copy2(f, sub / f.name)


def forget_variant(cache_dir: Path, sensing: bool) -> None:
    """Drop every variant with (or without) the sensors from the index of core's entry points (``WARM_ENTRIES``)
    in the cache at ``cache_dir``: those compile again, the stages they call still load."""
    code = ("from tiltsitl import core\n"
            "for entry in core.WARM_ENTRIES:\n"
            "    f = entry._cache._cache_file\n"
            "    index = f._load_index()\n"
            f"    f._save_index({{k: v for k, v in index.items() if (str(k[0][-2]) != 'none') != {sensing!r}}})\n")
    subprocess.run([sys.executable, "-c", code], env={**os.environ, "NUMBA_CACHE_DIR": str(cache_dir)}, check=True,
                   timeout=300, capture_output=True)


def set_param(gcs: Gcs, name: str, value: float) -> None:
    """PARAM_SET of a registry parameter, in its type on the wire (PX4's integers bytewise)."""
    kind = param_type_of(BY_NAME[name].integer)
    gcs.mav.param_set_send(1, 1, name.encode(), param_field(value, kind), kind)


def stalls(samples: list[tuple[float, int]]) -> float:
    """The longest wall interval (s) over which time_boot_ms did not advance, from (wall s, time_boot_ms)."""
    longest, since = 0.0, None
    last_ms = None
    for wall, ms in samples:
        if last_ms is None or ms > last_ms:
            if since is not None:
                longest = max(longest, wall - since)
            since, last_ms = wall, ms
    if since is not None and samples:
        longest = max(longest, samples[-1][0] - since)
    return longest


def measure(tree: Path, seconds: float) -> dict:
    """One server of ``tree`` on an empty cache: the switch's stall and how long until it took effect."""
    env_before = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="tiltsitl-cold-cache-") as cache:
        os.environ.update(NUMBA_CACHE_DIR=cache, PYTHONPATH=str(tree))
        port = free_udp_port()
        gcs = Gcs(port)
        try:
            with Sitl("--endpoint", f"udpout:127.0.0.1:{port}", start_timeout_s=SWITCH_START_TIMEOUT_S):
                gcs.wait("ATTITUDE", timeout_s=SWITCH_START_TIMEOUT_S)   # the loop runs: the default kernel is in
                t0 = time.monotonic()
                set_param(gcs, "SIM_SENS_PRESET", 1)
                samples, switched = [], None
                while time.monotonic() - t0 < seconds:
                    m = gcs.pump(0.05)
                    if m is not None and m.get_type() == "ATTITUDE":
                        samples.append((time.monotonic() - t0, m.time_boot_ms))
                    if switched is None and any("in effect" in t for t in gcs.texts):
                        switched = time.monotonic() - t0
                return {"tree": str(tree), "stall_s": stalls([(0.0, samples[0][1])] + samples) if samples else seconds,
                        "switched_s": switched, "sim_s": (samples[-1][1] - samples[0][1]) / 1e3 if samples else 0.0,
                        "wall_s": seconds, "texts": [t for t in gcs.texts if "SIM_SENS_PRESET" in t]}
        finally:
            gcs.close()
            os.environ.clear()
            os.environ.update(env_before)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tree", action="append", type=Path, help="source tree to serve (repeat; default: this one)")
    ap.add_argument("--seconds", type=float, default=240.0, help="wall seconds recorded after the switch")
    args = ap.parse_args(argv)
    for tree in args.tree or [ROOT]:
        r = measure(tree.resolve(), args.seconds)
        print(f"{r['tree']}: longest stall {r['stall_s']:.1f} s; {r['sim_s']:.1f} s simulated in {r['wall_s']:.0f} s "
              f"wall; in effect after {r['switched_s'] if r['switched_s'] is None else round(r['switched_s'], 1)} s; "
              f"{r['texts']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
