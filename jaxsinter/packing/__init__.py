"""Packing generation (size distributions to jammed, compacted sphere packings). Imports ``core``."""
