"""Studies: the five MoNet models trained and judged alike (monet-ros study)."""
