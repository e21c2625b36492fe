"""Data: the motions, the recorder and its HDF5 shards, and the frame-pair dataset."""
