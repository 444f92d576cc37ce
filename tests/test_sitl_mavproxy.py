"""MAVProxy, driven over its stdin, connects to the real server, names the mode, arms and disarms."""

import subprocess
import sys
import threading
import time

import pytest
from sitl_support import Server, free_udp_port

from tiltsitl.params import PARAMS

pytest.importorskip("MAVProxy")

SPEED = "2"


class MavProxy:
    """``mavproxy.py --master udpin:...`` with stdin and stdout piped."""

    def __init__(self, port: int):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--no-state"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.output: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.output.append(line)

    def text(self) -> str:
        return "".join(self.output)

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, fragment: str, timeout_s: float = 15.0, after: int = 0) -> int:
        """Wait until ``fragment`` appears in the output (past character ``after``); its position."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            i = self.text().find(fragment, after)
            if i >= 0:
                return i + len(fragment)
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never said {fragment!r}:\n{self.text()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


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
