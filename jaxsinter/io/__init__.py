"""Files: dp3D inputs, HDF5 run and packing files, TOML run configurations, runs to files."""
