"""Show files: the pydantic model (``skyform-show/1``), parsing and pure evaluation."""

from shared.show.evaluate import CompiledShow, compile_show
from shared.show.load import parse_show
from shared.show.model import Show

__all__ = ["CompiledShow", "Show", "compile_show", "parse_show"]
