"""Evaluation: a field's error against the exact distance, its pictures, and its query timings."""
