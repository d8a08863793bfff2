"""Skyform shared package."""
