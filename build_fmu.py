"""Build the plant and controller FMUs: ``python build_fmu.py [--out DIR] [--force]``.

The logic lives in :mod:`cosim.build` so that ``cosim run`` can rebuild stale
FMUs by itself; this script is the entry point the design card names.
"""

from __future__ import annotations

import sys

from cosim.build import main

if __name__ == "__main__":
    sys.exit(main())
