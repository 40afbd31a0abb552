"""Moved to pipeline/search/reference.py (bench/search.py times it too, and nothing outside tests/ imports tests/).

This re-export keeps bench/search.py's `from tests.search.reference import reference_search` working until
that line reads `from pipeline.search.reference import reference_search`; then delete this file.
"""
from pipeline.search.reference import *
from pipeline.search.reference import reference_search  # noqa: F401
