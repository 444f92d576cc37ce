"""``tiltsitl sweep --cluster``: real dask schedulers and workers on 127.0.0.1 (``dask scheduler`` /
``dask worker`` processes, and a LocalCluster), the same bytes as a local sweep, a worker killed with
SIGKILL mid-sweep, an interrupted sweep resumed, and the cluster's bad inputs."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import distributed  # the test extra pulls dask.distributed: the cluster path is always tested
import pytest
from test_sweep import MISSION as MINI_MISSION

from tiltsitl import cli
from tiltsitl.sweep import cluster as cluster_mod
from tiltsitl.sweep import parts

pytestmark = pytest.mark.slow(50)  # about 50 s on an idle machine: started early in a parallel run

BIN = Path(sys.executable).parent
START_DEADLINE_S = 90.0   # a scheduler and its workers up (importing dask and numba on a shared machine)
SWEEP_DEADLINE_S = 300.0
CHUNK_KEY = "tiltsitl-chunk-"   # the sweep's task keys: tiltsitl-chunk-ID-TOKEN (sweep/cluster.py)



def mini(duration_s: float) -> str:
    """The sweep tests' mini mission (a roll-and-climb step, 3 s) cut to another length."""
    return (MINI_MISSION.replace("duration_s = 3.0", f"duration_s = {duration_s}")
            .replace("window_s = [0.2, 3.0]", f"window_s = [0.2, {duration_s}]"))


@pytest.fixture(scope="module")
def mission_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mission") / "mini.toml"
    path.write_text(mini(1.0))
    return path


def _wait(predicate, deadline_s: float, what: str):
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"{what}: not within {deadline_s:g} s")


def alive(proc: subprocess.Popen, what: str) -> bool:
    if proc.poll() is not None:
        raise AssertionError(f"{what} exited with {proc.returncode}")
    return True


class Cluster:
    """A ``dask scheduler`` process and ``dask worker`` processes (no nanny: a killed worker stays dead)."""

    def __init__(self, tmp: Path):
        self.tmp, self.procs, self.workers = tmp, [], {}
        tmp.mkdir(parents=True, exist_ok=True)
        self.file = tmp / "scheduler.json"
        proc = subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                                 "--no-dashboard", "--scheduler-file", str(self.file)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.procs.append(proc)
        _wait(lambda: alive(proc, "dask scheduler") and self.file.is_file() and self.file.stat().st_size > 0,
              START_DEADLINE_S, "dask scheduler")
        self.address = json.loads(self.file.read_text())["address"]

    def add_worker(self, name: str, argv_prefix: list[str] | None = None, env: dict | None = None):
        argv = (argv_prefix or [str(BIN / "dask"), "worker"]) + [
            self.address, "--nthreads", "1", "--nworkers", "1", "--no-nanny", "--host", "127.0.0.1",
            "--no-dashboard", "--name", name, "--local-directory", str(self.tmp / name)]
        proc = subprocess.Popen(argv, env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        self.procs.append(proc)
        self.workers[name] = proc
        with distributed.Client(self.address, timeout=30) as client:
            _wait(lambda: alive(proc, f"dask worker {name}") and name in self.names(client), START_DEADLINE_S,
                  f"dask worker {name}")
        return proc

    @staticmethod
    def names(client) -> dict[str, str]:
        return {w["name"]: addr for addr, w in client.scheduler_info()["workers"].items()}

    def close(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:  # a worker still closing: what remains of it is ours to end
                p.kill()
                p.wait(timeout=20)


@contextmanager
def cluster(tmp: Path, workers: int):
    c = Cluster(tmp)
    try:
        for i in range(workers):
            c.add_worker(f"w{i}")
        yield c
    finally:
        c.close()


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory):
    with cluster(tmp_path_factory.mktemp("dask"), 2) as c:
        yield c


def sweep(mission: Path, out: Path, *extra: str) -> int:
    return cli.main(["sweep", str(mission), "--no-plots", "--out", str(out), *extra])


def same_bytes(a: Path, b: Path) -> None:
    for name in ("results.csv", "summary.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


# --- the same answer everywhere ----------------------------------------------------------------------

def test_a_grid_on_dask_workers_is_byte_identical_to_the_local_sweep(mission_file, tmp_path, two_workers):
    grid = ["--vary", "SIM_J_SCALE=0.5:1.5:5", "--vary", "CTL_RATE_HZ=500:1000:2"]
    assert sweep(mission_file, tmp_path / "here", *grid) == 0
    assert sweep(mission_file, tmp_path / "there", *grid, "--cluster", two_workers.address, "--chunk", "3") == 0
    same_bytes(tmp_path / "here", tmp_path / "there")
    # 2 runs x 2 rates are 4 batches of 5 vehicles: chunks of at most 3 never mix two batches
    assert len(parts.finished_chunks(tmp_path / "there")) == 4 * 2
    assert len((tmp_path / "here" / "results.csv").read_text().splitlines()) == 1 + 20


def test_a_seeded_monte_carlo_on_a_local_cluster_is_byte_identical_and_does_not_depend_on_chunking(
        mission_file, tmp_path):
    mc = ["--run", "eso", "--vary", "SIM_J_SCALE=0.5:2", "--vary", "SIM_MASS_SCALE=0.8:1.2",
          "--samples", "7", "--seed", "11"]
    assert sweep(mission_file, tmp_path / "here", *mc) == 0
    assert sweep(mission_file, tmp_path / "one", *mc, "--chunk", "1") == 0
    assert sweep(mission_file, tmp_path / "there", *mc, "--cluster", "local:2") == 0
    same_bytes(tmp_path / "here", tmp_path / "one")
    same_bytes(tmp_path / "here", tmp_path / "there")
    timing = json.loads((tmp_path / "there" / "timing.json").read_text())
    assert timing["cluster"] == "local:2" and timing["vehicle_steps"] == 7 * 1000


# --- nothing lost, nothing twice -----------------------------------------------------------------

def test_a_worker_killed_mid_sweep_costs_only_its_chunks(tmp_path, two_workers):
    """SIGKILL a worker while it flies a chunk: the scheduler runs that chunk again on the others and the
    table is the local one, byte for byte."""
    path = tmp_path / "long.toml"
    path.write_text(mini(3.0))
    grid = ["--run", "eso", "--vary", "SIM_J_SCALE=0.5:1.5:96", "--chunk", "8"]
    assert sweep(path, tmp_path / "here", *grid) == 0
    victim = two_workers.add_worker(f"victim-{tmp_path.name}")
    out = tmp_path / "there"
    proc = subprocess.Popen([str(BIN / "tiltsitl"), "sweep", str(path), "--no-plots", "--out", str(out),
                             "--cluster", two_workers.address, *grid], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        with distributed.Client(two_workers.address, timeout=30) as client:
            addr = Cluster.names(client)[f"victim-{tmp_path.name}"]
            held = _wait(lambda: [key for key in client.processing(workers=[addr])[addr]    # (not the sweep's
                                  if str(key).startswith(CHUNK_KEY)], SWEEP_DEADLINE_S,     # probe of the workers)
                         "the victim holding a chunk")
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=20)
        stdout, stderr = proc.communicate(timeout=SWEEP_DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert victim.returncode == -signal.SIGKILL
    assert proc.returncode == 0, stderr
    held_chunks = {int(str(key)[len(CHUNK_KEY):].split("-")[0]) for key in held}
    assert held_chunks and held_chunks <= parts.finished_chunks(out)  # run again elsewhere
    assert len(parts.finished_chunks(out)) == 96 // 8
    same_bytes(tmp_path / "here", out)


def test_an_interrupted_sweep_resumes_without_redoing_its_finished_chunks(mission_file, tmp_path):
    grid = ["--vary", "SIM_J_SCALE=0.5:1.5:60", "--chunk", "1"]
    assert sweep(mission_file, tmp_path / "here", *grid) == 0
    out = tmp_path / "there"
    proc = subprocess.Popen([str(BIN / "tiltsitl"), "sweep", str(mission_file), "--no-plots", "--out", str(out),
                             *grid], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait(lambda: len(parts.finished_chunks(out)) >= 3, SWEEP_DEADLINE_S, "three parts written")
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = {cid: parts.part_path(out, cid).stat().st_mtime_ns for cid in parts.finished_chunks(out)}
    assert 3 <= len(before) < 120 and not (out / "results.csv").exists()
    assert cli.main(["sweep", "--resume", str(out), "--no-plots"]) == 0
    after = {cid: parts.part_path(out, cid).stat().st_mtime_ns for cid in before}
    assert after == before  # finished chunks were not flown again
    assert len(parts.finished_chunks(out)) == 120
    same_bytes(tmp_path / "here", out)


# --- bad input ---------------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_a_clear_error(mission_file, tmp_path, capsys):
    address = f"tcp://127.0.0.1:{_free_port()}"
    assert sweep(mission_file, tmp_path / "out", "--vary", "SIM_J_SCALE=1:2:2", "--cluster", address) == 2
    err = capsys.readouterr().err
    assert f"no dask scheduler answers at {address}" in err and "dask scheduler" in err
    assert not parts.finished_chunks(tmp_path / "out")


def test_workers_without_tiltsitl_or_with_another_one_are_named_before_any_work(mission_file, tmp_path):
    """One worker cannot import tiltsitl, another imports a copy whose source differs by a comment."""
    other = tmp_path / "other"
    shutil.copytree(Path(cli.__file__).parent, other / "tiltsitl", ignore=shutil.ignore_patterns("__pycache__"))
    with (other / "tiltsitl" / "core.py").open("a") as f:
        f.write("\n# another version\n")
    with cluster(tmp_path / "dask", 0) as c:
        blocked = [sys.executable, "-c", "import sys; sys.modules['tiltsitl'] = None; "
                                         "from distributed.cli.dask_worker import main; sys.exit(main())"]
        c.add_worker("no-tiltsitl", argv_prefix=blocked)
        c.add_worker("other-tiltsitl", env={"PYTHONPATH": str(other)})
        res = subprocess.run([str(BIN / "tiltsitl"), "sweep", str(mission_file), "--vary", "SIM_J_SCALE=1:2:2",
                              "--no-plots", "--out", str(tmp_path / "out"), "--cluster", c.address],
                             capture_output=True, text=True, timeout=SWEEP_DEADLINE_S)
    assert res.returncode == 2, res.stderr
    lines = {line.strip() for line in res.stderr.splitlines()}
    assert any("tiltsitl is not installed there" in line for line in lines), res.stderr
    assert any("(source " in line and "not 0.1.0" in line for line in lines), res.stderr
    assert not parts.finished_chunks(tmp_path / "out")


def test_without_dask_the_cluster_option_says_how_to_install_it(mission_file, tmp_path):
    code = ("import sys; sys.modules['distributed'] = None; from tiltsitl import cli; "
            f"sys.exit(cli.main(['sweep', {str(mission_file)!r}, '--vary', 'SIM_J_SCALE=1:2:2', '--no-plots', "
            f"'--out', {str(tmp_path / 'out')!r}, '--cluster', 'local:2']))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=SWEEP_DEADLINE_S)
    assert res.returncode == 2
    assert "not installed" in res.stderr and "[cluster]" in res.stderr


@pytest.mark.parametrize("extra, fragment", [
    (["--cluster", "local:0"], "local:W needs a number of workers W >= 1"),
    (["--cluster", "http://x:1"], "expected tcp://HOST:PORT"),
    (["--chunk", "0"], "--chunk must be at least 1"),
    (["--vary", "CTL_RATE_HZ=500:1000:60000"], "more than 100,000: add --yes"),
])
def test_bad_cluster_options_fail_before_anything_flies(mission_file, tmp_path, capsys, extra, fragment):
    assert sweep(mission_file, tmp_path / "out", "--vary", "SIM_J_SCALE=1:2:2", *extra) == 2
    assert fragment in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_resume_needs_a_sweep_folder_and_nothing_else(mission_file, tmp_path, capsys):
    assert cli.main(["sweep", "--resume", str(tmp_path)]) == 2
    assert "no sweep.json there" in capsys.readouterr().err
    assert sweep(mission_file, tmp_path / "a", "--run", "eso", "--vary", "SIM_J_SCALE=1:2:2") == 0
    assert cli.main(["sweep", "--resume", str(tmp_path / "a"), "--vary", "SIM_J_SCALE=1:3:2"]) == 2
    assert "leave out --vary" in capsys.readouterr().err


def test_chunks_keep_the_task_overhead_small_and_every_worker_busy():
    # 20 ms per task against 10 ms per vehicle: 100 vehicles make the overhead 2 % of a chunk
    assert cluster_mod.chunk_size(0.02, 0.01, vehicles=10_000, threads=4, cap=10**6) == 100
    # 200 vehicles on 4 threads: 4 chunks per thread wins (ceil(200 / 16) = 13)
    assert cluster_mod.chunk_size(0.02, 0.01, vehicles=200, threads=4, cap=10**6) == 13
    assert cluster_mod.chunk_size(0.02, 0.01, vehicles=10_000, threads=4, cap=5) == 5  # the memory bound
    assert cluster_mod.chunk_size(0.0, 0.01, vehicles=3, threads=64, cap=10) == 1
    assert cluster_mod.parse_address("local:3") == cluster_mod.Address("local", workers=3)
    assert cluster_mod.parse_address("tcp://10.0.0.1:8786") == cluster_mod.Address("tcp", url="tcp://10.0.0.1:8786")
