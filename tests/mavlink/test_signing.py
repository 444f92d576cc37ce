"""MAVLink 2 signing: the key file (MAVProxy's passphrase hashing), what the vehicle's links take and
drop (unsigned, bad signature, replayed, each counted), and the real server flown by tilt-gcs's Link
with the key while an unkeyed sender and a replay of a captured command change nothing."""

import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import MAVProxy  # noqa: F401  a test dependency (pyproject.toml, [test]): missing, this file fails, not skips
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import MavProxy, Server, free_udp_port

from gcs.link import CommandFailed, Link
from tiltsitl.mavlink import modes, signing
from tiltsitl.mavlink.endpoint import exposure_warning, parse_url
from tiltsitl.mavlink.framing import Packer
from tiltsitl.mavlink.signing import Signing, SigningError

ROOT = Path(__file__).resolve().parents[2]
from tiltsitl.sitl.protocol.channel import Channel

PASSPHRASE = "correct-horse-battery-staple"
GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
PEER, OTHER_PEER = ("127.0.0.1", 40000), ("127.0.0.1", 40001)


def heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)


def arm_command(value=1.0):
    return mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, value,
                                                0, 0, 0, 0, 0, 0)


def gcs_packer(passphrase=PASSPHRASE, unix_s=None, link_id=0):
    """A ground station's packer; signing with ``passphrase`` unless None."""
    packer = Packer(GCS_SYSTEM, GCS_COMPONENT)
    if passphrase is not None:
        Signing(passphrase, time.time() if unix_s is None else unix_s, link_id).attach(packer._mav)
    return packer


def vehicle_channel(state=None):
    state = state or Signing(PASSPHRASE, time.time())
    ch = Channel("test", {}, 1)
    ch.use_signing(state)
    return ch, state


# --- the key ------------------------------------------------------------------------------------------

def test_the_key_is_sha256_of_the_passphrase_as_mavproxy_makes_it():
    from MAVProxy.modules.mavproxy_signing import SigningModule

    assert signing.passphrase_to_key(PASSPHRASE) == SigningModule.passphrase_to_key(None, PASSPHRASE)
    assert len(signing.passphrase_to_key(PASSPHRASE)) == 32


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_signing_key_command_writes_a_private_file_and_says_how_to_share_it(tmp_path):
    path = tmp_path / "key"
    run = lambda *a: subprocess.run([sys.executable, "-m", "tiltsitl.cli", "signing-key", str(path), *a],  # noqa
                                    capture_output=True, text=True, timeout=30)
    first = run()
    assert first.returncode == 0, first.stderr
    passphrase = signing.read_passphrase(path)
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert f"signing key {passphrase}" in first.stdout and f"--signing-key {path}" in first.stdout
    again = run()
    assert again.returncode == 1 and "exists" in again.stderr and signing.read_passphrase(path) == passphrase
    assert run("--force", "--passphrase", PASSPHRASE).returncode == 0
    assert signing.read_passphrase(path) == PASSPHRASE


@pytest.mark.parametrize("text, why", [("", "empty"), ("two words here\n", "blanks"), ("short\n", "at least"),
                                       ("pässphrase-long\n", "ASCII")])
def test_unusable_key_files_are_refused_with_the_reason(tmp_path, text, why):
    path = tmp_path / "key"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(SigningError, match=why):
        signing.read_passphrase(path)


# --- what a signed link takes and drops ------------------------------------------------------------------

def test_correctly_signed_packets_pass_and_the_others_are_dropped_and_counted_by_why():
    ch, state = vehicle_channel()
    gcs = gcs_packer()
    good = gcs.encode(heartbeat())
    assert [m.get_type() for m in ch.parse(good, PEER)] == ["HEARTBEAT"]
    assert ch.parse(gcs_packer(None).encode(arm_command()), PEER) == []
    assert ch.parse(gcs_packer("another-passphrase").encode(arm_command()), PEER) == []
    assert ch.parse(good, PEER) == []                   # the same packet again
    assert ch.parse(good, OTHER_PEER) == []             # ... from elsewhere
    other_channel = Channel("other", {}, 1)
    other_channel.use_signing(state)
    assert other_channel.parse(good, PEER) == []        # ... to another endpoint
    v1 = mavlink.MAVLink(None, GCS_SYSTEM, GCS_COMPONENT)
    assert ch.parse(arm_command().pack(v1, force_mavlink1=True), PEER) == []
    assert state.dropped == {"unsigned": 2, "bad signature": 1, "replayed": 3}
    assert state.last_peer == PEER
    assert [m.get_type() for m in ch.parse(gcs.encode(arm_command()), PEER)] == ["COMMAND_LONG"]
    assert ch.decode_errors == 5                         # the link's bad-packet count has them too (not the
                                                         # one on the other channel)


def test_a_new_stream_older_than_a_minute_is_a_replay():
    ch, state = vehicle_channel()
    stale = gcs_packer(unix_s=time.time() - 2 * signing.NEW_STREAM_WINDOW_S, link_id=7).encode(heartbeat())
    assert ch.parse(stale, PEER) == [] and state.dropped["replayed"] == 1


def test_a_forged_far_future_timestamp_does_not_lock_the_genuine_sender_out():
    ch, state = vehicle_channel()
    gcs = gcs_packer()
    assert ch.parse(gcs.encode(heartbeat()), PEER)
    forged = gcs_packer("attacker-passphrase", unix_s=time.time() + 1e6).encode(arm_command())  # same stream ids
    assert ch.parse(forged, OTHER_PEER) == [] and state.dropped["bad signature"] == 1
    assert [m.get_type() for m in ch.parse(gcs.encode(arm_command()), PEER)] == ["COMMAND_LONG"]


def test_the_vehicle_signs_what_it_sends_with_a_timestamp_that_keeps_up_with_the_wall_clock():
    start = time.time()
    ch, state = vehicle_channel(Signing(PASSPHRASE, start))
    ch.send(heartbeat())
    (packet,) = ch.take()
    assert packet[2] & mavlink.MAVLINK_IFLAG_SIGNED
    reader = Channel("gcs", {}, 255)
    reader.use_signing(Signing(PASSPHRASE, start))
    (msg,) = reader.parse(packet, PEER)
    assert msg.get_signed()
    state.tick(start + 3600.0)
    assert state.state.timestamp >= signing.timestamp_of(start + 3600.0)


def test_the_ground_station_link_ignores_a_vehicle_that_does_not_sign():
    fake = mavlink.MAVLink(None, 1, 1)
    unsigned = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                 0, 0, 0, 3).pack(fake)

    class Conn:
        def __init__(self):
            self.inbox = [unsigned]

        def recv(self, n):
            return self.inbox.pop() if self.inbox else b""

        def write(self, data):
            pass

        def select(self, timeout):
            pass

    keyed = Link(Conn(), "fake", signing=Signing(PASSPHRASE, time.time()))
    keyed.poll()
    assert keyed.state.heartbeat_wall_s is None and keyed.decode_errors == 1
    plain = Link(Conn(), "fake")
    plain.poll()
    assert plain.state.heartbeat_wall_s is not None


def test_endpoints_default_to_loopback_and_others_are_flagged_without_a_key():
    assert parse_url("udpin::14550").host == "127.0.0.1"
    assert exposure_warning(parse_url("udpin:127.0.0.1:14550")) is None
    assert "listens beyond this machine" in exposure_warning(parse_url("udpin:0.0.0.0:14550"))
    assert "another machine" in exposure_warning(parse_url("udpout:192.0.2.7:14550"))


# --- the real server --------------------------------------------------------------------------------

class SentLog:
    """A Link's log that keeps what the ground station sent."""

    def __init__(self):
        self.sent: list[bytes] = []

    def write(self, packet: bytes, time_us: int) -> None:
        if packet[5] == GCS_SYSTEM:
            self.sent.append(bytes(packet))

    def flush_if_due(self) -> None:
        pass


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_a_keyed_ground_station_flies_and_nothing_unsigned_forged_or_replayed_is_taken(tmp_path):
    key = tmp_path / "key"
    key.write_text(PASSPHRASE + "\n")
    port = free_udp_port()
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    log = SentLog()
    try:
        with Server("--endpoint", f"udpin:127.0.0.1:{port}", "--speed", "4", "--signing-key", str(key),
                    "--param", "MIS_TAKEOFF_ALT=1") as srv:
            with Link.open(f"udpout:127.0.0.1:{port}", signing=Signing.from_file(key, time.time()), log=log) as link:
                link.wait_vehicle(10.0)
                link.arm()
                captured_arm = [p for p in log.sent if p[7] == mavlink.MAVLINK_MSG_ID_COMMAND_LONG][-1]
                link.disarm()
                link.wait_for(lambda m: not link.state.armed, 5.0, "disarmed")

                def hostile(packet):
                    attacker.sendto(packet, ("127.0.0.1", port))
                    link.poll(0.1)

                hostile(captured_arm)                                           # replayed
                hostile(gcs_packer(None).encode(arm_command()))                 # unsigned, spoofing our ids
                hostile(gcs_packer("attacker-passphrase").encode(arm_command()))  # bad signature
                hostile(gcs_packer(None).encode(mavlink.MAVLink_param_set_message(
                    1, 1, b"MPC_LAND_SPEED", 3.0, mavlink.MAV_PARAM_TYPE_REAL32)))
                link.poll(0.5)
                assert not link.state.armed

                assert link.set_param("MPC_LAND_SPEED", 1.0) == 1.0      # the key's writes are taken
                link.arm()
                link.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
                link.wait_for(lambda m: any("Takeoff complete" in t for t in link.state.statustexts)
                              and link.state.custom_mode == modes.HOLD, 10.0, "the takeoff")
                hostile(gcs_packer(None).encode(mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0)))  # forced disarm
                for _ in range(5):                                              # unsigned setpoints, offboard
                    hostile(gcs_packer(None).encode(mavlink.MAVLink_set_position_target_local_ned_message(
                        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 2552, 5.0, 5.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0)))
                hostile(gcs_packer(None).encode(mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    modes.MAIN_OFFBOARD, 0, 0, 0, 0, 0)))
                link.poll(0.3)
                assert link.state.armed and link.state.custom_mode == modes.HOLD
                held = link.state.position_target
                assert held is not None and abs(held.x) < 0.01 and abs(held.z + 1.0) < 0.05   # still the hold point
                last = [0.0]

                def stream():                                                   # signed setpoints: taken
                    if time.monotonic() - last[0] >= 0.05:
                        last[0] = time.monotonic()
                        link.send(mavlink.MAVLink_set_position_target_local_ned_message(
                            0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 2552, 0.3, 0.0, -1.0, 0, 0, 0, 0, 0, 0, 0, 0))

                stream()
                link.set_mode(modes.OFFBOARD, on_poll=stream)
                there = lambda m: m is not None and m.get_type() == "LOCAL_POSITION_NED" and abs(m.x - 0.3) < 0.02  # noqa
                link.wait_for(there, 10.0, "the vehicle at the signed setpoint", on_poll=stream)
                link.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
                link.wait_for(lambda m: not link.state.armed, 10.0, "the landing")
                texts = link.state.statustexts
            assert srv.stop() == 0
        console = srv.console()
        assert any(t.startswith("Signing: dropped") for t in texts), texts   # told to the pilot, signed
        assert "replayed 1" in console and "bad signature 1" in console and "unsigned" in console
        assert "signing dropped" in console.splitlines()[-1]
        assert "param set" not in console and "Disarmed in flight" not in console
    finally:
        attacker.close()


def test_a_ground_station_without_the_key_hears_the_vehicle_but_cannot_command_it(tmp_path):
    key = tmp_path / "key"
    key.write_text(PASSPHRASE + "\n")
    port = free_udp_port()
    with Link.open(f"udpin:127.0.0.1:{port}") as link:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--signing-key", str(key)) as srv:
            link.wait_vehicle(10.0)                          # signed telemetry reads without the key
            with pytest.raises(CommandFailed, match="no COMMAND_ACK"):
                link.arm(attempts=2)
            assert not link.state.armed
            assert srv.stop() == 0
    assert "Signing: dropped" in srv.console() and "Armed" not in srv.console()


def test_tilt_gcs_fly_refuses_an_unusable_key_file(tmp_path):
    bad = tmp_path / "key"
    bad.write_text("\n")
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", str(ROOT / "mission" / "case_a.toml"), "--signing-key", str(bad),
                           "--timeout", "0.1"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "signing key" in done.stderr and "empty" in done.stderr


@pytest.mark.slow(10)   # seconds on an idle machine: make test-slow
def test_mavproxy_with_the_passphrase_arms_the_vehicle_and_without_it_cannot(tmp_path):
    key = tmp_path / "key"
    key.write_text(PASSPHRASE + "\n")
    port = free_udp_port()
    mp = MavProxy(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "2", "--signing-key", str(key)) as srv:
            at = mp.expect("LOITER>")                      # it reads the signed telemetry without a key
            mp.send("arm throttle")                        # unsigned: dropped
            time.sleep(1.5)
            assert "ARMED" not in mp.text()[at:]
            mp.send(f"signing key {PASSPHRASE}")           # what `tiltsitl signing-key` tells the user to type
            at = mp.expect("Setup signing key", after=at)
            mp.send("arm throttle")
            at = mp.expect("ARMED", after=at)
            mp.send("disarm")
            mp.expect("DISARMED", after=at)
            assert srv.stop() == 0
        console = srv.console()
        assert console.count("Armed in HOLD") == 1 and "Signing: dropped" in console
    finally:
        mp.close()
