"""``python -m delaystab_ros.reproduce --out DIR [--quick]``."""
import sys

from .command import main

sys.exit(main())
