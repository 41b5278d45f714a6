"""``python3 -m yade_fe2`` is the ``yade-fe2`` command line."""
from .cli import main

raise SystemExit(main())
