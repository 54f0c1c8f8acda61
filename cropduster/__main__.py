"""`python -m cropduster ...` is the `cropduster` command."""

from cropduster.cli import main

raise SystemExit(main())
