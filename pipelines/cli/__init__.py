"""``pipelines``: simulate, decode, replay, ESP and demo commands (one module per command here)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    import pipelines.cli as package
    from logtools.cli import run

    return run("pipelines", "Drive-log replay, mass estimation and load-adaptive ESP simulation.", package, argv)


if __name__ == "__main__":
    sys.exit(main())
