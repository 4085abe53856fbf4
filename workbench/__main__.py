"""``python -m workbench ...``: the ``workbench`` command line."""

from workbench.cli.main import main

main()
