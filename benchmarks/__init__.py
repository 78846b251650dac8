"""Benchmarks of nsp-env, run as ``python -m benchmarks`` (see ``benchmarks/__main__.py``)."""
