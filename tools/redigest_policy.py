"""Upgrade policy files to the behaviour digest (format version 2), in place.

    python tools/redigest_policy.py swooper_rt/policies/*.npz

A version-1 file is upgraded only if its weights digest still matches its weights and the
upgraded file passes the loader's self-test; a current file is only verified.
"""

from __future__ import annotations

import sys

from swooper_rt.control.policy import PolicyError, redigest_policy


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    code = 0
    for name in argv:
        try:
            policy = redigest_policy(name)
        except PolicyError as exc:
            print(f"refused: {exc}", file=sys.stderr)
            code = 2
            continue
        print(f"{name}: policy_sha256 {policy.sha256[:12]} (self-test passed)")
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
