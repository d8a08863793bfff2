"""Skyform companion package."""
