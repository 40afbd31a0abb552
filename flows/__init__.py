"""Prefect flows and tasks that wire pipeline stages to the warehouse."""
