"""How eaog is run: the `eaog` command, setup and test scripts, benchmarks."""
