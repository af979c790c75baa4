"""``python -m cablecal.cli``."""

from . import main

main()
