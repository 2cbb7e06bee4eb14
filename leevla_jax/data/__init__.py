"""Data: LIBERO-layout HDF5 reading, normalization statistics, chunking and batch iteration."""
