"""``python -m vpc train ...`` (also the entry point for ``torchrun ... -m vpc train ...``)."""

import sys

from .cli import main

sys.exit(main())
