"""The robot and what acts on it: immutable, validated descriptions (tubes, sections, base,
loads, actuation limits, the measurement model of a real robot) and robot files (TOML).
The lowest layer: it imports nothing else of the package."""
