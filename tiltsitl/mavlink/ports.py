"""Where a vehicle's MAVLink links are: PX4 SITL's UDP ports, for one vehicle and for many.

One vehicle (``tiltsitl serve``): telemetry to 14550 (a GCS: QGroundControl, ``tilt-gcs``) and to 14540
(the offboard API: MAVSDK), listening on 14580 (PX4-Autopilot ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink).
Many (``--count N``, PX4's multi-vehicle SITL, the same file with ``px4_instance``): vehicle i (0-based)
is system 1 + i, sends to 14540 + i (from instance 10 on all to 14549, to keep off 14550), and to 14550,
and listens on 14580 + i. Vehicle 0 of a swarm is thus on the one vehicle's ports. ``offset`` moves
every port (several swarms on one machine). The ground station reaches vehicle k on ``listen_port(k - 1)``.
"""

from __future__ import annotations

import random
import socket

from tiltsitl.mavlink.endpoint import DEFAULT_HOST

MAX_COUNT = 254                  # MAVLink system ids 1..254 (255 is the ground station's)
OFFBOARD_PORT, GCS_PORT, LISTEN_PORT = 14540, 14550, 14580
PX4_SHARED_FROM, PX4_SHARED_OFFBOARD_PORT = 10, 14549
# the one vehicle's links, as URLs (tiltsitl.mavlink.endpoint)
DEFAULT_ENDPOINTS = (f"udpout:{DEFAULT_HOST}:{GCS_PORT}", f"udpout:{DEFAULT_HOST}:{OFFBOARD_PORT}",
                     f"udpin:{DEFAULT_HOST}:{LISTEN_PORT}")


def offboard_port(i: int, offset: int = 0) -> int:
    """Where vehicle i sends its offboard link (PX4: 14540 + i, from instance 10 on 14549)."""
    return offset + (OFFBOARD_PORT + i if i < PX4_SHARED_FROM else PX4_SHARED_OFFBOARD_PORT)


def listen_port(i: int, offset: int = 0) -> int:
    return offset + LISTEN_PORT + i


def gcs_port(offset: int = 0) -> int:
    return offset + GCS_PORT


def ephemeral_low() -> int:
    """The first port the kernel hands out to unbound sockets (Linux's ip_local_port_range; 32768 else)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
            return int(f.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


def free_port_offset(count: int, rng=None) -> int:
    """A port offset (from 1000) at which the GCS port and the listening ports of ``count`` vehicles are
    free now (several swarms on one machine, tests, the bench), every port below the kernel's ephemeral
    range: there, any socket's send (the swarm's own udpout links among them) may take one first."""
    rng = rng or random.Random()
    top = max(1010, ephemeral_low() - LISTEN_PORT - count)
    for _ in range(100):
        off = rng.randrange(1000, top, 10)
        socks = []
        try:
            for port in [gcs_port(off)] + [listen_port(i, off) for i in range(count)]:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((DEFAULT_HOST, port))
            return off
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no free range of {count + 1} ports found")
