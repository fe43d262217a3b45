"""Benchmarks behind ``metacal bench TARGET``; each module has ``add_arguments`` and ``run``."""
