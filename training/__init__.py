"""Datasets, encoder networks, meta-learning and export (the only subpackage importing torch)."""
