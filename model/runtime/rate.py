"""The rate every model is trained and run at, and the node steps at."""

FPS = 25  # Human3.6M's 50 Hz files, every second row
FRAME_NS = 1_000_000_000 // FPS  # 40 ms between frames
