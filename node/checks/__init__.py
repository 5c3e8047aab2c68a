"""Developer checks of the node: benchmarks, dropout, separation, safety and real-recording checks."""
