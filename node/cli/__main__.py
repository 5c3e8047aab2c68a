"""`python -m skelcast.node.cli`: the `skelcast` command, as the console script runs it."""

import sys

from skelcast.node.__main__ import main

sys.exit(main())
