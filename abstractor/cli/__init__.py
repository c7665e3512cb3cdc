"""The `abstractor` command line: a thin layer over importable functions."""
