"""Files in and out: the subject file, importer-driven ingest and its quality checks,
force-platform sites, the recorded-to-model muscle map, and the dataset store (manifest,
Parquet/JSON, staging, lock).
"""
