"""``python -m act3d.cli ...`` (e.g. under ``torchrun -m act3d.cli train ...``): the ``act3d`` command."""

import sys

from act3d.cli import main

sys.exit(main())
