"""Data and recordings I/O, numpy only: Human3.6M and CMU mocap, real depth-camera recordings, MCAP recordings, the demo clip and the simulated camera."""
