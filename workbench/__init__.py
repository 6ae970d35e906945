"""Workbench: replay to Rerun, error analysis, reports, annotations and sample-data generation."""
