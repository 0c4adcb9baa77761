"""``python -m rmfcli``."""

from rmfcli.cli import main

main()
