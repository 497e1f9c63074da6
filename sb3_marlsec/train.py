"""``python -m sb3_marlsec.train ...`` is ``marlsec train ...``."""

from __future__ import annotations

import sys
from collections.abc import Sequence

from sb3_marlsec.cli import main as cli_main


def main(argv: Sequence[str] | None = None) -> int:
    return cli_main(["train", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
