"""Results files (HDF5, h5py): every atomic write and read goes through `files`; one module per kind
(`simulation`, `montecarlo`, `sweep`, `tune`) holds its layout.
"""
