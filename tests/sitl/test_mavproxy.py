"""MAVProxy, driven over its stdin, connects to the real server, names the mode, arms and disarms."""

import MAVProxy  # noqa: F401  a test dependency (pyproject.toml, [test]): missing, these tests fail, not skip
from sitl_support import MavProxy, Server, free_udp_port

from tiltsitl.base.params import PARAMS

SPEED = "2"


def test_mavproxy_names_the_mode_arms_and_disarms():
    port = free_udp_port()
    mp = MavProxy(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
            mp.expect("Detected vehicle 1:1")
            mp.expect("Mode LOITER")            # PX4's AUTO.LOITER, which it knows by the autopilot type
            mp.expect(f"Received {len(PARAMS)} parameters")  # by PARAM_VALUE, once its MAVFTP try got a NAK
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
