"""``python -m diar_sim.checks``."""

from .cli import main

raise SystemExit(main())
