"""`python -m cropduster ...` is the `cropduster` command."""

from cropduster.cli.main import main

raise SystemExit(main())
