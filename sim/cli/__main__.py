"""``python -m sim.cli``: the ``npb`` command (``sim.cli.main``), for ``torchrun -m``."""

from sim.cli.main import main

raise SystemExit(main())
