"""`python -m myodex_warp` is the `myodex` command line."""

import sys

from myodex_warp.cli import main

sys.exit(main())
