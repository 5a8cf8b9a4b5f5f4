"""`python -m scheduler.cli`: the `rfqd-rt` command."""

import sys

from scheduler.cli.main import main

sys.exit(main())
