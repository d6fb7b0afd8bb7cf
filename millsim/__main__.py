"""`python -m millsim ...`: the same command line as the `millsim` entry point."""
from millsim.job.cli import entry

entry()
