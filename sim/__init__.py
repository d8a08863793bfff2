"""Skyform sim package."""
