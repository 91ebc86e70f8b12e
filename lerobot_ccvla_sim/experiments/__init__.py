"""Experiments run through lerobot's own CLIs: resumable plans and result tables."""
