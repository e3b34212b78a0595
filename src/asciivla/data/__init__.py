"""The dataset: its format (rows, Parquet shards, manifest) and `asciivla generate`."""
