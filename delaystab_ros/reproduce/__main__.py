"""``python -m delaystab_ros.reproduce --out DIR [--quick]``: ``delaystab reproduce``."""
import sys

from ..cli import main

sys.exit(main(['reproduce'] + sys.argv[1:]))
