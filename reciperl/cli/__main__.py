"""``python -m reciperl.cli ...``: the same command line as ``reciperl ...``."""

import sys

from reciperl.cli import main

sys.exit(main())
