"""File schemas shared by the libraries and the command line (datasets, flight logs)."""
