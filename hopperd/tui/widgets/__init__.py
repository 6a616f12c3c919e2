"""The console's widgets, one small widget per file."""
