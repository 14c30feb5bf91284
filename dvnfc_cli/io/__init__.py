"""Sources and sinks on files: bag reading, image decoding, MCAP writing, TUM."""
