"""Plant identification from logged constant-velocity tests (see issue 3)."""
