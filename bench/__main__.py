"""``python -m bench``: the speed figures (see ``bench.run``)."""

import sys

from bench.run import main

sys.exit(main())
