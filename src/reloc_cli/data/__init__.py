"""Dataset readers: every supported layout becomes one list of Frame records."""
