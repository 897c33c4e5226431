"""Everything Rerun: entity paths, logging functions, blueprint, read-back."""
