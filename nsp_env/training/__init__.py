"""Learning NSP-SFM and the trajectory predictors from recorded data (stages, pipeline, export)."""
