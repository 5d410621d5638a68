"""The `ctr` command line: one module per command family, translating options into library
calls and library errors into option names."""
