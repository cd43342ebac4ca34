"""Text of the tables and summaries the tools print."""
from __future__ import annotations

from typing import Optional, Union

__all__ = ['fmt']


def fmt(value: Optional[Union[float, str]], digits: int = 3, missing: str = '-') -> str:
    """A number with ``digits`` decimals; ``missing`` for None (an event that did not
    happen); a string as it is."""
    if value is None:
        return missing
    if isinstance(value, str):
        return value
    return f'{value:.{digits}f}'
