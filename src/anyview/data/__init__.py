"""The free-view dataset: zarr store, generation, reading."""
