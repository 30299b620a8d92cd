"""``calib``: field calibration commands (one module per command in this package)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    import calib.cli as package
    from logtools.cli import run

    return run("calib", "Calibrate powertrain friction loss (eq. 6) and equivalent inertia (eq. 7) from drive logs.",
               package, argv)


if __name__ == "__main__":
    sys.exit(main())
