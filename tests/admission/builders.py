"""Show builders: :mod:`tests.support.shows`."""

from tests.support.shows import hover, light_program, skyc_bytes, skyc_show, varint, zip_bytes

__all__ = ["hover", "light_program", "skyc_bytes", "skyc_show", "varint", "zip_bytes"]
