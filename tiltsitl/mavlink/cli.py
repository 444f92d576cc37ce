"""``tiltsitl signing-key FILE``: the command line of MAVLink signing (the signing itself: ``mavlink/signing.py``).

Writes a new passphrase (random, or ``--passphrase``) to FILE, readable by its owner only, and prints how to
hand it to the vehicle, tilt-gcs and MAVProxy.
"""

from __future__ import annotations

import secrets
import sys

from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.mavlink.signing import PASSPHRASE_BYTES, SigningError, check_passphrase, write_key_file


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "signing-key", help="write a MAVLink signing key file (a passphrase) for serve, tilt-gcs and MAVProxy",
        description="Write a new passphrase to FILE (readable by you only). The MAVLink 2 signing key is "
                    "SHA-256(passphrase), as MAVProxy computes it, so the same passphrase works in "
                    "`tiltsitl serve --signing-key FILE`, `tilt-gcs fly ... --signing-key FILE` and MAVProxy's "
                    "`signing key PASSPHRASE`.")
    p.add_argument("file", metavar="FILE", help="key file to write")
    p.add_argument("--passphrase", metavar="TEXT", help="use this passphrase (default: a random one)")
    p.add_argument("--force", action="store_true", help="overwrite FILE if it exists")
    p.set_defaults(func=run)


def run(args) -> int:
    try:
        passphrase = check_passphrase(args.passphrase) if args.passphrase is not None \
            else secrets.token_hex(PASSPHRASE_BYTES)
        write_key_file(args.file, passphrase, overwrite=args.force)
    except SigningError as e:
        print(f"tiltsitl signing-key: {e}", file=sys.stderr)
        return EXIT_USAGE
    except FileExistsError:
        print(f"tiltsitl signing-key: {args.file} exists (--force overwrites it)", file=sys.stderr)
        return EXIT_FAILURE
    except OSError as e:
        print(f"tiltsitl signing-key: cannot write {args.file}: {e.strerror}", file=sys.stderr)
        return EXIT_FAILURE
    print(sharing_instructions(args.file, passphrase))
    return EXIT_OK


def sharing_instructions(path: str, passphrase: str) -> str:
    return "\n".join([
        f"wrote the signing passphrase to {path} (mode 0600); key = SHA-256(passphrase), as in MAVProxy",
        f"  vehicle:  tiltsitl serve --signing-key {path} ...",
        f"  tilt-gcs: tilt-gcs fly MISSION.toml --signing-key {path} ...",
        "  MAVProxy: once connected, type",
        f"              signing key {passphrase}",
        "            (`signing setup` would also send the key to the vehicle, which ignores it), or put the line",
        f"              127.0.0.1:14550 {passphrase}",
        "            (the address of its --master) into ~/.mavproxy/signing.keys",
        "Anyone with the passphrase can command the vehicle: share it as you would a password.",
    ])
