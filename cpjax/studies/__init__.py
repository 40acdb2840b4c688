"""Studies: the evaluation protocol, sweeps and tables built on the attacks (one floor above them)."""
