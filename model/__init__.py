"""Skeletons, rotations, mocap data (numpy only) and the forecasting models (torch, imported separately)."""
