"""spikefuse."""
