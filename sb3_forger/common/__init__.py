"""What every part of the package shares: type aliases, atomic file writes, argument checks and JSON helpers."""
