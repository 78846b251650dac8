"""Evaluation on the ETH/UCY and SDD test sets: best-of-K metrics, scoring, per-scene reports."""
