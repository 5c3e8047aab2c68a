"""Evaluation, numpy only (torch only to score a checkpoint): the paper's tables, real recordings, radius and safety fits, baselines, rendering and motion transfer."""
