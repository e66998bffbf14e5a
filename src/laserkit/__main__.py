"""``python -m laserkit`` runs the command line."""

from laserkit.cli.main import main

raise SystemExit(main())
