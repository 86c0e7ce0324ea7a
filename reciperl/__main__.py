"""``python -m reciperl ...``: the same command line as ``reciperl ...``."""

import sys

from reciperl.cli import main

sys.exit(main())
