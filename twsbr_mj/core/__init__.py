"""What every room uses: the exception classes, validators, JSON, tables, names and choices."""
