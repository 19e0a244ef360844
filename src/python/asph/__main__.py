"""`python -m asph` is the `asph` command (also under mpirun)."""
import sys

from .cli import main

sys.exit(main())
