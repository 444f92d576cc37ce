"""MAVProxy, driven over its stdin, connects to the real server, names the mode, arms and disarms."""

import time

import MAVProxy  # noqa: F401  a test dependency (pyproject.toml, [test]): missing, these tests fail, not skip
import pytest
from sitl_support import MavProxy, Server, free_udp_port

from tiltsitl.base.params import PARAMS

SPEED = "2"


@pytest.mark.slow(23)   # seconds on an idle machine: make test-slow
def test_mavproxy_names_the_mode_arms_and_disarms():
    port = free_udp_port()
    mp = MavProxy(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
            mp.expect("Detected vehicle 1:1")
            mp.expect("Mode LOITER")            # PX4's AUTO.LOITER, which it knows by the autopilot type
            # @PARAM/param.pck by MAVFTP, as it tries first. MAVProxy runs up to 5 FTP sessions at once (an
            # ArduPilot habit); this vehicle has PX4's one, so the others wait for a NAK and a retry (MAVProxy:
            # "FTP: no sessions available, waiting to retry"), which on a loaded machine takes seconds
            mp.expect(f"Received {len(PARAMS)} parameters (ftp)", timeout_s=45.0)
            at = mp.expect("LOITER>")
            mp.send("arm throttle")
            at = mp.expect("ARMED", after=at)
            mp.send("disarm")
            mp.expect("DISARMED", after=at)
            assert "fence breach" not in mp.text()
            assert srv.stop() == 0
        assert "Armed in HOLD" in srv.console() and "Disarmed" in srv.console()
    finally:
        mp.close()


def wpl_110(rows) -> str:
    """A QGC WPL 110 file (MAVProxy's `wp save` format): seq current frame command p1-p4 x y z autocontinue."""
    lines = ["QGC WPL 110"] + ["\t".join(str(v) for v in (i, 0, *row, 1)) for i, row in enumerate(rows)]
    return "\n".join(lines) + "\n"


def list_waypoints(mp, after: int, attempts: int = 3) -> int:
    """``wp list``, typed again as a user would when MAVProxy, still busy with its parameter download over
    MAVFTP right after connecting, lets the first one go unanswered (seen on a loaded machine)."""
    for attempt in range(attempts):
        mp.send("wp list")
        try:
            return mp.expect("Requesting 4 waypoints", timeout_s=10.0, after=after)
        except AssertionError:
            if attempt == attempts - 1:
                raise


@pytest.mark.slow(8)   # seconds on an idle machine: make test-slow
def test_mavproxy_wp_load_wp_list_and_fence_load(tmp_path):
    lat, lon = 47.397742, 8.545594
    rows = [(3, 22, 0, 0, 0, 0, lat, lon, 3.0),             # takeoff to 3 m
            (3, 16, 0, 0, 0, 0, lat + 4e-5, lon, 3.0),       # 4.4 m north
            (3, 16, 1.5, 0, 0, 0, lat + 4e-5, lon + 6e-5, 4.0),
            (2, 20, 0, 0, 0, 0, 0, 0, 0)]                    # return to launch
    wp_file = tmp_path / "square.waypoints"
    wp_file.write_text(wpl_110(rows))
    fence_file = tmp_path / "fence.txt"   # MAVProxy's point list: return point, the polygon, the closing point
    square = [(lat + 3e-4, lon + 4e-4), (lat + 3e-4, lon - 4e-4), (lat - 3e-4, lon - 4e-4), (lat - 3e-4, lon + 4e-4)]
    fence_file.write_text("\n".join(f"{a:.7f} {b:.7f}" for a, b in [(lat, lon), *square, square[0]]) + "\n")
    port = free_udp_port()
    mp = MavProxy(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
            at = mp.expect("LOITER>")
            mp.send(f"wp load {wp_file}")
            at = mp.expect("Sent all 4 waypoints", after=at)
            at = list_waypoints(mp, after=at)
            for command, frame, x, y, z in [(22, 3, lat, lon, 3.0), (16, 3, lat + 4e-5, lon, 3.0),
                                            (16, 3, lat + 4e-5, lon + 6e-5, 4.0), (20, 2, 0, 0, 0)]:
                at = mp.expect(f"{command} {frame} {x:.10f}"[:-3], after=at)   # degE7 shown to 10 places
            mp.send(f"fence load {fence_file}")
            mp.expect("Sent all 5 fence items", after=at)
            deadline = time.monotonic() + 10.0
            while "fence of 5 items uploaded" not in srv.console() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert srv.stop() == 0
        console = srv.console()
        assert "mission of 4 items uploaded" in console and "fence of 5 items uploaded" in console
        assert "refused" not in console
    finally:
        mp.close()
