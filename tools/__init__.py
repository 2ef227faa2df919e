"""Command-line tools, benchmarks and evaluation scripts (the top layer: may import everything)."""
