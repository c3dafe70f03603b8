"""Files: map files (.npz), exports (CSV, PLY, OctoMap, PNG), the original codes' YAML configs, safe
writes, and what reads a map whatever stores it (datasets are read by tibki.readers)."""
