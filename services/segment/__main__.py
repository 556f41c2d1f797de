"""`python -m services.segment`: the same as `walkweigh segment`."""

import sys

from services.cli import main

sys.exit(main(["segment", *sys.argv[1:]]))
