"""``python -m rcmdp_lp``: the ``rcmdp`` command line (the same as the ``rcmdp`` console script).

Examples
--------
``python -m rcmdp_lp certify --example`` prints the certified bracket of the
bundled example policy and exits 0 (see docs/cli.md).
"""

from __future__ import annotations

import sys

from rcmdp_lp.cli import main

__all__: list[str] = []

if __name__ == "__main__":
    sys.exit(main())
