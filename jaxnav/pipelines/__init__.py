"""Work made of several runs: DAgger rounds and config sweeps."""
