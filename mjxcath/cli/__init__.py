"""Command-line entry points: ``mjxcath-train``, ``mjxcath-eval``, ``mjxcath-export``, ``mjxcath-bench``."""
