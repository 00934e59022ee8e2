"""What is stored: episodes recorded as deterministic, sha256-verified shards, split by episode."""
