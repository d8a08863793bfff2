"""Skyform gcs package."""
