"""Command line: parsers and wiring only; every command calls library functions."""
