"""`python -m services.store`: the same as `walkweigh store`."""

import sys

from services.cli import main

sys.exit(main(["store", *sys.argv[1:]]))
