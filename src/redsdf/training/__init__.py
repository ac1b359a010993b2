"""Training: the loss of eq. 4 as pure functions, and the one training loop over a dataset."""
