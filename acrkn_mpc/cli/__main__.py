"""``python -m acrkn_mpc.cli``: the same as the ``acrkn-mpc`` console script."""

import sys

from acrkn_mpc.cli import main

sys.exit(main())
