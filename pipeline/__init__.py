"""Pure stages: arrays in, arrays out. No Prefect, no storage."""
