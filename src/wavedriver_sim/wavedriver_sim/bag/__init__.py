"""Bag files: reading (with salvage), writing, the recorder node, analysis and playback."""
