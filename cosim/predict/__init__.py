"""Linear sampled-data predictions of the loop, beside the co-simulation."""
