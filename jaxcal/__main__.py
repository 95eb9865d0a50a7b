"""``python -m jaxcal`` is the ``jaxcal`` command."""

from jaxcal.cli import main

raise SystemExit(main())
