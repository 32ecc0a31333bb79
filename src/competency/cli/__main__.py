"""``python -m competency.cli``: the ``competency`` command."""

from competency.cli import main

main()
