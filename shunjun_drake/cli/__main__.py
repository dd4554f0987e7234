"""`python -m shunjun_drake.cli` is the `shunjun` command."""

import sys

from shunjun_drake.cli import main

sys.exit(main())
