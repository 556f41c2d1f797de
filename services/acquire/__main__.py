"""`python -m services.acquire`: the same as `walkweigh acquire`."""

import sys

from services.cli import main

sys.exit(main(["acquire", *sys.argv[1:]]))
