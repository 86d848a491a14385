"""Command-line tools: run, evaluate, benchmark, generate_bag."""
