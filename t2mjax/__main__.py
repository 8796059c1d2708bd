"""`python -m t2mjax`: the command line (t2mjax.cli)."""

import sys

from t2mjax.cli import main

sys.exit(main())
