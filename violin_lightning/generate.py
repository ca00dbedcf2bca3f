"""``violin-generate``: motion from an audio file (not yet available)."""

from __future__ import annotations

import sys

NOT_YET_AVAILABLE = True


def main(argv: list[str] | None = None) -> int:
    print("violin-generate: not yet available (generation has not landed)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
