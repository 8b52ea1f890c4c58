"""Data: the frame interface, readers for every source, the rig format and training samples."""
