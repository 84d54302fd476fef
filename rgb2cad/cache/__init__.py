"""HDF5 formats (render shards, descriptor repositories): their readers and writers."""
