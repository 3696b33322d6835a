"""``python -m era.cli``: the ``era`` command."""

from era.cli.main import main

raise SystemExit(main())
