"""`python -m protocol.mavlink genkey PATH [--passphrase P]`: write a MAVLink signing key file."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    pass
from protocol.mavlink.signing import generate_key_file, key_from_passphrase


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m protocol.mavlink genkey PATH`: write a new signing key file."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m protocol.mavlink", description="MAVLink signing key tools")
    sub = parser.add_subparsers(dest="cmd", required=True)
    gen = sub.add_parser("genkey", help="write a random 32-byte MAVLink signing key as 64 hex characters")
    gen.add_argument("path")
    gen.add_argument("--passphrase", help="derive the key as MAVProxy's `signing setup PASSPHRASE` does "
                                          "(SHA-256), instead of drawing it at random")
    args = parser.parse_args(argv)
    if args.cmd == "genkey":
        if args.passphrase is None:
            generate_key_file(args.path)
        else:
            fd = os.open(args.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(key_from_passphrase(args.passphrase).hex() + "\n")
        print(f"wrote {args.path}")
    return 0




if __name__ == "__main__":
    raise SystemExit(main())
