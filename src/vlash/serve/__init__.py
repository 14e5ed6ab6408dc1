"""`vlash serve`: one policy served to robots on other machines (`vlash run --server`)."""
