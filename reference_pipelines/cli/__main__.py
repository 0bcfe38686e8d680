"""``python -m v2g.reference_pipelines.cli``: the same as ``bi-flowgs``."""

import sys

from . import main

sys.exit(main())
