"""The package's version and one-line description (the command line's `--version` and `--help`,
the checkpoints' and reports' stamps)."""
__version__ = "0.1.0"
DESCRIPTION = "millsim: CNC milling simulation with an exact embedded mesh Boolean engine."
