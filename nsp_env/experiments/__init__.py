"""Experiments: the paper's density generalisation, benchmarks of policies and predictors."""
