"""``python -m sb3_mapd``."""

import sys

from sb3_mapd.cli import main

sys.exit(main())
