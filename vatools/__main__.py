"""``python -m vatools`` is the ``vatools`` command."""

from .cli import main

raise SystemExit(main())
