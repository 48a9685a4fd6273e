"""``python -m pocli``."""

from pocli.cli import main

raise SystemExit(main())
