"""The paper's section 5 study (being split into modules by job)."""

from .analyse import *  # noqa: F401,F403
from .analyse import __all__, _clean, _sizes_from_json, _spread  # noqa: F401
