"""Console scripts: thin argument parsing around the library."""
