"""Reading and writing for people and files: CSV batch runs that never lose finished rows,
progress bars, and figures."""
