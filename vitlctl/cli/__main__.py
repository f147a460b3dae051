"""``python -m vitlctl.cli``: the same as the ``vitlctl`` console script."""

from vitlctl.cli import main

main()
