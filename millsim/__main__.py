"""`python -m millsim ...`: the same command line as the `millsim` entry point."""
import sys

from millsim.cli import main

sys.exit(main())
