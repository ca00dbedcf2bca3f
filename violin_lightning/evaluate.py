"""``violin-evaluate``: every metric on the test split for an M checkpoint (not yet available)."""

from __future__ import annotations

import sys

NOT_YET_AVAILABLE = True


def main(argv: list[str] | None = None) -> int:
    print("violin-evaluate: not yet available (the evaluate entry point has not landed)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
