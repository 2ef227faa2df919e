"""Evaluations: accuracy against ground truth (rendered corridors, York Urban photographs, simulated runs)."""
