"""Standard-library helpers with no knowledge of flies: atomic file writes, deferred Ctrl-C, and the code
version a result was made with."""
