"""Routes grouped by resource; every one under /v1 (health and metrics at the root)."""
