"""The streaming node: per-track 25 Hz buffers, the forecaster, messages and ZeroMQ, its assembly and the CLI."""
