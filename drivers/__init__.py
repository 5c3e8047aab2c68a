"""Skeleton sources (replay, serial mocap bridge, DepthAI camera), one file each."""
