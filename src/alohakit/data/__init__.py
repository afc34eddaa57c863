"""Demonstration data: the Episode schema, ACT-layout HDF5 files, training datasets."""
