"""``python -m fitting calibrate|predict|demo`` (same as the ``fitting`` console script)."""
import sys

from .cli import main

sys.exit(main())
