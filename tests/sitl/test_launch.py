"""The one launcher of ``tiltsitl serve`` (tests, demo, bench): ready within its deadline, its ports, its
console, SIGTERM to a clean exit, and an exit code that is checked: a SITL that fails to start, crashes,
or exits otherwise than expected makes the caller fail, never pass unnoticed."""

import signal

import pytest
from sitl_support import Gcs

from tiltsitl.base.exitcodes import EXIT_USAGE
from tiltsitl.launch import READY_LINE, Sitl, SitlError, free_udp_port


def test_it_starts_ready_exposes_its_ports_and_stops_with_exit_code_0(tmp_path):
    port, other = free_udp_port(), free_udp_port()
    gcs = Gcs(port)
    console = tmp_path / "sitl.log"
    try:
        with Sitl("--endpoint", f"udpout:127.0.0.1:{port}", "--endpoint", f"udpin:127.0.0.1:{other}",
                  "--speed", "2", console_path=console) as sitl:
            assert sitl.ports == [port, other] and sitl.alive
            assert READY_LINE in sitl.console()            # ready: the banner is complete
            gcs.connect()                                  # and it is flying behind its sockets
            gcs.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= 100)
            gcs.connect()                                  # its peer known now: this heartbeat reaches it
            gcs.wait("HEARTBEAT")
        assert sitl.returncode == 0 and not sitl.killed
        assert sitl.stop() == 0                            # asked again: the same code
    finally:
        gcs.close()
    summary = sitl.summary()
    assert summary["asked_speed"] == 2.0 and summary["sim_s"] >= 0.1 and summary["received_packets"] >= 1
    assert console.read_text() == sitl.console()           # the console file is the whole console


def test_a_sitl_that_cannot_start_is_an_error_naming_its_exit_code_and_why():
    with pytest.raises(SitlError, match=r"exited with 2(.|\n)*did you mean POS_K_X"):
        Sitl("--param", "POS_KX=1").start()


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_an_unexpected_exit_code_fails_the_with_block():
    with pytest.raises(SitlError, match="exited with -9, expected 0"):
        with Sitl("--endpoint", f"udpout:127.0.0.1:{free_udp_port()}") as sitl:
            sitl.proc.kill()                               # as a crash would end it
            sitl.proc.wait(timeout=10)
    with Sitl("--endpoint", f"udpout:127.0.0.1:{free_udp_port()}", expect_exit=-signal.SIGKILL) as sitl:
        assert sitl.kill() == -signal.SIGKILL              # expected: passes


def test_an_error_in_the_block_is_not_hidden_by_the_exit_check():
    with pytest.raises(ZeroDivisionError):
        with Sitl("--endpoint", f"udpout:127.0.0.1:{free_udp_port()}") as sitl:
            sitl.proc.kill()
            1 / 0
    assert sitl.returncode == -signal.SIGKILL


def test_a_sitl_that_ignores_sigterm_is_killed_and_reported(tmp_path):
    with pytest.raises(SitlError, match="did not stop within"):
        with Sitl("--endpoint", f"udpout:127.0.0.1:{free_udp_port()}", stop_timeout_s=1.0) as sitl:
            sitl.proc.send_signal(signal.SIGSTOP)          # stopped: SIGTERM stays pending, it cannot exit
    assert sitl.killed and sitl.returncode == -signal.SIGKILL


def test_check_before_stop_is_a_mistake():
    with pytest.raises(SitlError, match="before stop"):
        Sitl().check()


def test_exit_usage_is_the_code_of_bad_arguments():
    sitl = Sitl("--speed", "0")
    with pytest.raises(SitlError):
        sitl.start()
    assert sitl.returncode == EXIT_USAGE
