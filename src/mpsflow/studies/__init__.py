"""Studies built on the solver: parameter sweeps and the paper's negative-pressure study."""
