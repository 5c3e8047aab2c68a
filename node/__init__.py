"""The streaming node: configuration, command line, and (later) ring buffers, forecasting, publishing."""
