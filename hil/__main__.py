"""`python -m hil` runs the `hil` command."""

from hil.cli import main

raise SystemExit(main())
