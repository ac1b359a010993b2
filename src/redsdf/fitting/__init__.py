"""Fitting: a body to a checked model in one call (data, training, evaluation), per network or per link, and the
comparison with DeepSDF and ECoMaNN."""
