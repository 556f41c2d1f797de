"""`python -m services.estimate`: the same as `walkweigh estimate`."""

import sys

from services.cli import main

sys.exit(main(["estimate", *sys.argv[1:]]))
